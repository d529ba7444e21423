# sim_bridge_node's defaults, loaded first by `ros2 run intent_decision sim_bridge_node` (a --params-file
# or -p overrides them). Every value equals the node's declared default (its --help);
# test/test_ros_params.py keeps the two equal: change both.
sim_bridge:
  ros__parameters:
    scenario: straight_road
    episodes: 3
    seed: 0
    mode: lockstep        # lockstep | realtime
    deadline_s: 5.0       # [s] wait for a maneuver before IDLE (realtime: min(deadline, 1/f))
    publish_frames: false
    stream_qos: reliable  # reliable (lockstep) | sensor_data (realtime)
    wait_for_subscribers: 3   # predictor, planner, trainer (the stack sets its own count)
    start_timeout_s: 30.0
    overrides: "{}"
    frame_id: world       # header.frame_id of the vehicle_states published (the nodes taking them: the same)
    autostart: true       # configure + activate at start, run the episodes, exit
