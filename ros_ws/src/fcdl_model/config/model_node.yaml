# Parameters of model_node (fcdl_model).
model_node:
  ros__parameters:
    checkpoint: ""           # fcdl_model checkpoint; empty: build an untrained model
    model: fcdl              # used without checkpoint: fcdl | ncd | oracle | cdl | grader | mlp | modular | gnn
    model_seed: 0            # parameter init seed (untrained) and online-learning sampling
    spec_source: env_spec    # untrained model's spec: env_spec (from /env_spec) | params
    env: chemical            # spec_source = params: chemical | magnetic
    task: train
    device: cpu
    torch_threads: 1         # 0: torch default
    publish_lcg: true
    publish_lcg_image: true  # /lcg/image with every /lcg; /lcg/codes/image (latched)
    diagnostics_period: 1.0  # seconds between /diagnostics arrays (0.0: off)
    rollout_memo: true       # reuse next states of rows seen by earlier /rollout calls (exact)
    min_lcg_subscribers: 0   # queue /lcg until this many readers matched (recorder: 1)
    queue_depth: 1000        # /state and /action subscription depth
    max_request_rows: 4096   # sample-steps (batch_size x horizon) per /predict or /rollout request
    service_queue_depth: 1000 # requests that may wait per service (rclpy default: 10)
    online_learning: false   # gradient steps on observed transitions (clean states only)
    batch_size: 32
    learning_rate: 0.0001
    train_every: 1           # one update per this many new transitions
    warmup: 64               # transitions before the first update
    buffer_size: 20000
    checkpoint_every: 0      # updates between atomic checkpoints (0: only at shutdown)
    checkpoint_out: ""       # where online learning writes checkpoints
