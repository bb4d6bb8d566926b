# Zero torque on every joint: a baseline that tests the pipeline (the heavy joint damping keeps the biped up).
name: zero
