# `make demo`: the 4-node stack in lockstep on the default scenario.
stack:
  scenario: straight_road
  episodes: 3
  seed: 0
  layout: split   # split: predictor_node + planner_node; fused: decision_node (one process, one callback)
  # checkpoint: path/to/ours.pt   (default: the shipped runtime weights checkpoints/<scenario>/<method>_seed1.npz: ours on the roundabout, ours_plan elsewhere; the trainer learns from the .pt beside them)
sim_bridge:
  ros__parameters:
    mode: lockstep
    deadline_s: 5.0
    publish_frames: false
    stream_qos: reliable
predictor:
  ros__parameters:
    stream_qos: reliable
planner:
  ros__parameters:
    stream_qos: reliable
    intention_timeout_s: 2.0
    shield: true   # ours_plan_shield, the best row of Table II (docs/planning.md)
decision:          # the fused layout's node (stack: layout: fused)
  ros__parameters:
    stream_qos: reliable
    shield: true
trainer:
  ros__parameters:
    stream_qos: reliable
    batch_steps: 100000  # no update during the demo: the metrics stay those of the checkpoint
