# ours_plan from a teacher warm start on intersection_v0: joint PPO from the student of
#   intent-decision teach --method ours_plan --scenario intersection_v0 --seed 1 --out runs/teacher/intersection_v0_plan_s1.pt --rounds 4 --episodes 50 --workers 2
# then
#   scripts/experiments/experiment.sh ours_plan intersection_v0 1 30000 teacher_plan "" config/experiments/teacher_plan_intersection_v0.yaml
init_checkpoint: runs/teacher/intersection_v0_plan_s1.pt
