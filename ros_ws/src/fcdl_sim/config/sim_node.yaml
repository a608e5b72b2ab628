# Parameters of sim_node (fcdl_sim). Override with --ros-args -p key:=value.
sim_node:
  ros__parameters:
    env: chemical            # chemical | magnetic
    rule: full_fork          # Chemical variant: full_fork | full_chain
    task: train              # train | test1 | test2 | test3 (Magnetic: train | test)
    noise: 100.0             # noisy-sensor scale sigma on the task's noisy nodes
    noisy_nodes: [-1]        # [-1]: the task's default noisy nodes (test1: 1-2, ...)
    mechanism_seed: 0        # Chemical mechanism networks (must match the model's data)
    mechanisms: ""           # path of saved mechanisms (.npz); overrides mechanism_seed
    seed: 0                  # seed of the first reset (negative: OS entropy)
    max_episodes: 0          # stop after this many episodes (0: run forever)
    max_steps: 0             # episode length; 0: the env's own (Chemical: 25)
    backend: robosuite       # Magnetic only: robosuite (the Panda) | mujoco (same scene, fast)
    min_subscribers: 1       # publish the first state once /state has this many readers
    frame_id: sim
    service_queue_depth: 1000 # /reset requests that may wait (rclpy default: 10)
    publish_scene: true      # Magnetic: /scene/markers + /scene/poses with every state
    diagnostics_period: 1.0  # seconds between /diagnostics arrays (0.0: off)
