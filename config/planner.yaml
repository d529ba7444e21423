planner:
  ros__parameters:
    use_sim_time: true
    checkpoint: checkpoints/straight_road/ours.pt
    scenario: straight_road
    stream_qos: reliable
    intention_timeout_s: 1.0   # [s] wall time to wait for intentions before deciding without
