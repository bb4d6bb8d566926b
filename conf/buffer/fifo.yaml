# The "traditional" buffer of Figure 2: first in, first out, transition by transition.
kind: fifo
capacity_transitions: 240000  # as many transitions as the weighted buffer can hold (600 × 400)
sampler: slice
slice_len: 50
