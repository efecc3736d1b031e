# `flexjoint sweep config/sweep_example.yaml [--workers N | --scheduler tcp://HOST:8786]`
# Runs: the product of the grid's lists, the zip axis and the random draws (here 3 x 3 = 9).
# Keys: parameters of the base file as for `flexjoint run --set` (control.gamma_1), one entry of
# a list (arm.stiffness[0]), or plant.KEY: the plant only, the controller keeps the base model.
/**:
  ros__parameters:
    sweep:
      base: paper.yaml                # relative to this file
      duration: 30.0                  # [s] of each run (3 rounds of the paper's task)
      law: flexible                   # or rigid (default: control.law of each run)
      set:                            # fixed overrides of every run
        task.nu: 10.0
      grid:                           # a list, or {linspace | geomspace: [first, last, n]}
        control.gamma_1: [5.0, 10.0, 20.0]
        control.K_f: {geomspace: [0.25, 1.0, 3]}
      # zip:                          # lists of one length, varied together (one axis)
      #   control.gamma_2: [0.5, 1.0, 2.0]
      #   task.nu_1: [0.05, 0.1, 0.2]
      # random:                       # `samples` draws per key (one axis), reproducible
      #   seed: 7
      #   samples: 4
      #   keys:
      #     plant.arm.stiffness[0]: {uniform: [1500.0, 2500.0]}   # model error on joint 1
      #     control.gamma_2: {loguniform: [0.5, 2.0]}             # or normal, {choice: [...]}
      metrics: [tip_error_free, lambda_error, V_tau0, impacts, rounds_completed, saturations,
                penetration, non_finite]
      rank_by: tip_error_free_rms     # lower is better
