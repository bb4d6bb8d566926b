# dm_control's stock planar walker, for comparison with public results (1000 steps of 25 ms).
name: walker-walk
options:
  time_limit: 25.0
