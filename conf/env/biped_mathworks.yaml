# The biped with MathWorks' densities: 500 kg/m³ torso and legs, 1000 kg/m³ feet.
defaults:
  - biped
  - _self_
name: biped_mathworks
