# The paper's biped (Table 2): density 1.05 g/cm³ for every body, MathWorks' joint damping of 1 N·m·s/rad
# (Table 2's "0.001 Ns/cm" is not a unit a hinge can have). Every key of `options` is an option of
# wnepo.envs.biped.walk; others (any BipedParameters field) can be added with `+env.options.NAME=VALUE`.
name: biped
options:
  time_limit: 10.0            # Tf, s: 400 control steps of Ts = 0.025 s
  contact_noise: 0.1          # relative σ of the Gaussian noise on contact stiffness and damping, per reset
  normalized_z_reward: false  # true: the paper's reading, ẑ = (z - z0)/0.05 inside Eq. 26's square
  joint_damping: 1.0          # N·m·s/rad
  physics_timestep: 0.000625  # s; must divide Ts (see wnepo.envs.biped.DEFAULT_PHYSICS_TIMESTEP for why)
