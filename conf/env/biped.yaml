# The paper's biped (Table 2): density 1.05 g/cm³ for every body, MathWorks' joint damping of 1 N·m·s/rad.
name: biped
options: {}           # task options of wnepo.envs.biped.walk, e.g. {contact_noise: 0.0, joint_damping: 0.5}
