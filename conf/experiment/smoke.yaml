# @package _global_
# A budget under which any method finishes in about a minute: `wnepo-train +experiment=smoke algo=...`.
budget:
  episodes: 4
eval:
  trials: 3
video: false
