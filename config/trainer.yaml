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
    autostart: false
