# predictor_node's defaults, loaded first by `ros2 run intent_decision predictor_node` (a --params-file
# or -p overrides them). Every value equals the node's declared default (its --help);
# test/test_ros_params.py keeps the two equal: change both.
# decision_node loads this file, then planner.yaml.
predictor:
  ros__parameters:
    use_sim_time: true
    checkpoint: ""   # "" = the shipped runtime weights of `scenario` (checkpoints/<scenario>/<method>_seed1.npz, no torch needed: ours on the roundabout, ours_plan elsewhere); a .pt needs torch
    scenario: straight_road
    stream_qos: reliable
    backend: ""      # inference backend: numpy | torch ("" = the checkpoint's: numpy)
    frame_id: world  # header.frame_id of the vehicle_states taken (others dropped: reason frame_id) and of what it publishes; e.g. map
    autostart: false  # true: configure + activate at start (else: ros2 lifecycle set / a lifecycle manager)
