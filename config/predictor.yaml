predictor:
  ros__parameters:
    use_sim_time: true
    checkpoint: ""   # "" = the shipped weights of `scenario` (checkpoints/<scenario>/ours_seed<K>.pt)
    scenario: straight_road
    stream_qos: reliable
    backend: ""      # inference backend: numpy | torch ("" = the checkpoint's: numpy)
    autostart: false  # true: configure + activate at start (else: ros2 lifecycle set / a lifecycle manager)
