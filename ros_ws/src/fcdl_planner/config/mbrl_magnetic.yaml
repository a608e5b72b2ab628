# MBRL loop on Magnetic (robosuite Panda reaching a ball; docs/magnetic.md). Keys not set
# here come from the Magnetic preset (fcdl_planner.config.ENV_PRESETS) and the defaults;
# override with --set key.sub=value. Run: train --config <this file> [--model ncd ...]
env:
  name: magnetic
  backend: robosuite     # robosuite (the Panda, faithful) | mujoco (same scene, ~8x faster)
  num_envs: 10           # parallel training envs
  test_tasks: [test]     # one object black, box at N(0, 100^2) m: the paper's downstream test
  num_test_envs: 10      # one test episode per env at every evaluation
model:
  name: fcdl             # fcdl | ncd | oracle | mlp | modular | gnn
  config: {}             # Magnetic model defaults: normalize; FCDL/NCD learn_upper, learn_action,
                         # reg_coef 0.1 (fcdl_model.config.ENV_MODEL_DEFAULTS)
train:
  total_steps: 5000      # loop steps (50,000 transitions), a budget that fits 2 CPU cores
  init_steps: 500        # random-action warm-up loop steps
  test_freq: 500
cem:
  horizon: 1             # the paper's Magnetic planner
  num_candidates: 64
  num_elites: 32
  num_iters: 5
  epsilon: 0.0
  action_noise: 1.0e-4   # Gaussian exploration noise on the planned action (training only)
