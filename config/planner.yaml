# planner_node's defaults, loaded first by `ros2 run intent_decision planner_node` (a --params-file
# or -p overrides them). Every value equals the node's declared default (its --help);
# test/test_ros_params.py keeps the two equal: change both.
# decision_node loads predictor.yaml, then this file.
planner:
  ros__parameters:
    use_sim_time: true
    checkpoint: ""   # "" = the shipped runtime weights of `scenario` (checkpoints/<scenario>/<method>_seed1.npz, no torch needed: ours on the roundabout, ours_plan elsewhere); a .pt needs torch
    scenario: straight_road
    stream_qos: reliable
    backend: ""      # inference backend: numpy | torch ("" = the checkpoint's: numpy)
    frame_id: world  # header.frame_id of the vehicle_states taken (others dropped: reason frame_id) and of what it publishes; e.g. map
    intention_timeout_s: 1.0   # [s] wall time to wait for intentions before deciding without
    autostart: true   # configure + activate at start (false: bring-up by ros2 lifecycle set / a lifecycle manager)
    map: ""   # Lanelet2 map (.osm) to plan on ("" = the scenario's road, as evaluate; shipped: intent_decision/maps/data/<scenario>.osm; docs/maps.md)
    interactive: false   # the interactive planner (maneuver sequences against SVs that react, each on its most likely route) instead of the shield
    shield: false     # prediction shield (ours_shield): veto maneuvers whose rollout collides with the SVs' futures
    shield_horizon_s: 3.2     # [s] rollout length
    shield_margin_m: 0.5      # [m] clearance that still counts as a collision
    shield_max_wait_s: 0.0    # [s] standing longer, move off as soon as FASTER is safe
    shield_progress: auto     # FASTER whenever safe: auto (per scenario) | true | false
    shield_predictions: both  # decoded | cv | both
    shield_keep_clear: true   # standing still inside an intersection counts as a collision
    shield_cv_lanes: auto     # constant-velocity futures along: auto (per scenario) | straight | nearest (lane branch) | all (every branch)
