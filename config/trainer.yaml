# trainer_node's defaults, loaded first by `ros2 run intent_decision trainer_node` (a --params-file
# or -p overrides them). Every value equals the node's declared default (its --help);
# test/test_ros_params.py keeps the two equal: change both.
trainer:
  ros__parameters:
    use_sim_time: true
    checkpoint: ""   # "" = the shipped weights of `scenario` (checkpoints/<scenario>/<method>_seed1.pt: ours on the roundabout, ours_plan elsewhere)
    scenario: straight_road
    stream_qos: reliable
    batch_steps: 1024
    output_dir: runs/trainer
    bags: [""]
    reload_nodes: predictor,planner  # set each node's `checkpoint` to the new file, then call its ~/reload
    autostart: false  # true: configure + activate at start (else: ros2 lifecycle set / a lifecycle manager)
