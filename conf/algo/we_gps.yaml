# @package _global_
# WE-GPS (§4.1.3): GPS whose policy trains on the weighted buffer (`buffer=weighted`, the default).
defaults:
  - gps
  - _self_
algo:
  name: we_gps
