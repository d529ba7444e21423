# ours_teacher on intersection_v0 from the larger warm start (6 rounds x 60 episodes), maneuvers held 1 s.
#   intent-decision teach --scenario intersection_v0 --seed 1 --config config/experiments/hold_1s.yaml --out runs/teacher/intersection_v0_s1_large.pt --rounds 6 --episodes 60 --workers 2
decision_period: 5
init_checkpoint: runs/teacher/intersection_v0_s1_large.pt
