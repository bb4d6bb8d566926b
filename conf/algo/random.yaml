# Uniformly random normalised actions in [-1, 1].
name: random
