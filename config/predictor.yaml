predictor:
  ros__parameters:
    use_sim_time: true
    checkpoint: checkpoints/straight_road/ours.pt
    scenario: straight_road
    stream_qos: reliable
