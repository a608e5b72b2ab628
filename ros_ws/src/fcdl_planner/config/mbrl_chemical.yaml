# MBRL loop on Chemical (paper budget). Same keys configure scripts/train.py,
# scripts/reproduce.py and the cem node. Override with --set key.sub=value.
seed: 1
device: cpu
run_dir: null            # null: runs/<env>_<rule>_<model>_s<seed>
torch_threads: 1         # 1: deterministic across machines, no oversubscription; 0: torch default
env:
  name: chemical
  rule: full_fork        # full_fork | full_chain
  num_envs: 10           # parallel training envs (one loop step = num_envs transitions)
  test_tasks: [test1, test2, test3]   # n = 2 / 4 / 6 noisy nodes
  num_test_envs: 10      # one test episode per env and task at every evaluation
  noise_scale: 100.0     # sigma of the multiplicative sensor noise in the tests
  seed_stride: 10000     # env k is seeded seed + 10000 * k
  train_flag_prob: 0.9   # per-episode train/eval split of the replay buffer
  backend: robosuite     # Magnetic only (robosuite | mujoco)
model:
  name: fcdl             # fcdl | ncd | oracle | mlp | modular | gnn
  config: {}             # model hyperparameters, passed to fcdl_model.build_model
                         # (incl. the optimizer's lr: 1e-4 and grad_clip_norm: 20000)
  batch_size: 256        # sequences per update
  n_step: 3              # open-loop prediction steps per sequence
train:
  total_steps: 16100     # loop steps (161,000 transitions with 10 envs)
  init_steps: 1000       # random-action warm-up loop steps
  updates_per_step: 1    # gradient steps per loop step after the warm-up
  test_freq: 1000        # downstream tests + ID/OOD accuracy every test_freq loop steps
  eval_batch_size: 256   # ID accuracy batch (eval split, 3-step)
  ood_batch_size: 1024   # OOD accuracy batch (local-context transitions)
  checkpoint_freq: 1000  # resumable checkpoint every checkpoint_freq loop steps
  plot_freq: 4000        # run-directory plots every plot_freq loop steps and at the end
  overlap: false         # plan and update in two threads (same numbers; wants 2 free cores)
  progress: true         # tqdm progress bar
replay:
  capacity: 1000000
  max_sample_time: 128   # max uses of a row as a training start index
cem:
  horizon: 3
  num_candidates: 64
  num_elites: 32
  num_iters: 5
  epsilon: 0.05          # one coin flip for all envs, training only
  init_std: null         # continuous actions only (Magnetic)
  min_std: 0.001
  momentum: 0.0
  action_noise: 0.0
  warm_start: false
  warm_start_mix: 0.1
  dedup: null            # null: on for discrete actions (exact for deterministic rollouts)
