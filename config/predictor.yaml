predictor:
  ros__parameters:
    use_sim_time: true
    checkpoint: ""   # "" = the shipped weights of `scenario` (checkpoints/<scenario>/<method>_seed1.pt: ours_plan on the intersections, ours elsewhere)
    scenario: straight_road
    stream_qos: reliable
    backend: ""      # inference backend: numpy | torch ("" = the checkpoint's: numpy)
    autostart: false  # true: configure + activate at start (else: ros2 lifecycle set / a lifecycle manager)
