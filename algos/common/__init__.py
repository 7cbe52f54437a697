"""Pieces shared by TRPO, SLBO, SLBO-MSE and MB-TRPO, one module each:

- `normaliser.RunningNormaliser`: running mean/std of states (exact parallel-variance merge).
- `policy.GaussianPolicy`: 32-32 tanh Gaussian policy with state-independent log-std.
- `value.ValueFunction` / `value.ValueFitter`: 64-64 tanh V(s) and its Adam minibatch fit.
- `gae.gae_advantages`: GAE with the time-out / terminal distinction.
- `trpo_step.trpo_update`: one TRPO update (GAE, natural-gradient step with line search,
  value fit) on a `TransitionBatch` from the real task or a learned model.
- `tanh_mlp`: hand-written forward/reverse-mode derivatives of tanh MLPs, weights as [W^T; b]
  blocks (speed).
"""
