"""A small run config shared by the protocol tests and the GPU tests: two load steps of a
40-disc cohesive sample loaded 10x faster than the default (8,180 and 3,780 steps on the CPU),
snapshots (and, where rendered, frames) every 1000 steps."""

SMALL = """
[system]
n = 40
packing_fraction = 0.45
seed = 3
[controller]
max_inertial_number = 1e-2
[loading]
P_star = [0.5, 1.0]
window = 300
max_steps = 100000
[output]
snapshot_every = 1000
frame_every = 1000
frame_size = 64
render = false
"""
