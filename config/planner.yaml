planner:
  ros__parameters:
    use_sim_time: true
    checkpoint: ""   # "" = the shipped weights of `scenario` (checkpoints/<scenario>/ours_seed<K>.pt)
    scenario: straight_road
    stream_qos: reliable
    backend: ""      # inference backend: numpy | torch ("" = the checkpoint's: numpy)
    intention_timeout_s: 1.0   # [s] wall time to wait for intentions before deciding without
