# yaml-language-server: $schema=../octosplat.schema.json
# The smoke mission over the wire: the mapper drives a robot through Zenoh exactly as it drives
# the real one (deploy/README.md). Start the simulated robot first, then the mapper:
#   octosplat sim-robot configs/smoke.yaml            # listens on tcp/127.0.0.1:7447 (like the bridge)
#   octosplat run configs/smoke_wire.yaml
# The robot renders smoke.yaml's greenhouse row and segments its frames (noisy oracle, the run's
# seed); only camera messages cross the wire, so this run has no ground truth to evaluate against.
extends: smoke.yaml

scene:
  type: live
  # the base waypoints of smoke.yaml's greenhouse row 1 (x y z yaw), to full precision
  waypoints:
    - [0.3333333333333333, -0.75, 0.35, 0.0]
    - [1.0, -0.75, 0.35, 0.0]
    - [1.6666666666666667, -0.75, 0.35, 0.0]
    - [1.6666666666666667, 0.75, 0.35, 3.141592653589793]
    - [1.0, 0.75, 0.35, 3.141592653589793]
    - [0.3333333333333333, 0.75, 0.35, 3.141592653589793]

transport:
  type: zenoh
  connect: ["tcp/127.0.0.1:7447"]
  expect_labels: true        # the robot segments its own frames

segmenter:
  type: upstream             # use the labels and confidence that arrive with each frame

robot:
  # timeout_s: a goal without a frame at it is skipped; robot_timeout_s: a robot that went away
  # (killed, restarted) is waited for this long, then the run stops, resumable with --resume
  executor: {type: transport, timeout_s: 30.0, robot_timeout_s: 60.0}

output:
  dir: runs/smoke_wire
