# ours_teacher on intersection_v0: joint PPO from the teacher warm start, maneuvers held 1 s.
#   intent-decision teach --scenario intersection_v0 --seed 1 --config config/experiments/hold_1s.yaml --out runs/teacher/intersection_v0_s1.pt --rounds 4 --episodes 50
model: {decision_period: 5}
init_checkpoint: runs/teacher/intersection_v0_s1.pt
