# Parameters of cem_node (fcdl_planner). Defaults: the reference Chemical CEM.
cem_node:
  ros__parameters:
    seed: 0                  # CEM seed; each plan re-seeds from (seed, episode, step)
    deterministic: true      # false: epsilon-random exploration
    horizon: 3
    num_candidates: 64
    num_elites: 32
    num_iters: 5
    epsilon: 0.05            # exploration probability (deterministic: false only)
    dedup: false             # false: one /rollout call per CEM iteration (all candidates)
    service_timeout: 2.0     # seconds per /rollout call before the plan is retried
    wait_log_period: 2.0     # seconds between "waiting for the model" messages
    torch_threads: 1
    min_subscribers: 1       # answer once /action has this many readers
    diagnostics_period: 1.0  # seconds between /diagnostics arrays (0.0: off)
