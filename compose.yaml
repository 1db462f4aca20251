# ILoSA as one container per service plus a Zenoh router, for deployments across machines.
# Build once (`docker compose build`), then `docker compose up`. Every service runs the same
# console command a developer runs by hand, as a Zenoh client of the router. To put the plant on
# the robot's PC and the policy elsewhere, run the plant's command there with
# `--connect tcp/<router-host>:7447` (see README, "Across two machines").
# tests/services/test_compose.py runs each command below as a local process on loopback.

x-ilosa: &ilosa
  build: .
  image: ilosa:0.1
  environment:
    MUJOCO_GL: egl
  volumes:
    - ./out:/out
  depends_on:
    - router

services:
  router:
    build: .
    image: ilosa:0.1
    command: ["ilosa", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "7447:7447"

  plant:
    <<: *ilosa
    command: ["ilosa", "plant", "--mode", "client", "--connect", "tcp/router:7447",
              "--scene", "unplug", "--clock", "realtime", "--rate", "100"]

  policy:
    <<: *ilosa
    command: ["ilosa", "policy", "--mode", "client", "--connect", "tcp/router:7447",
              "--clock", "realtime", "--rate", "100", "--model", "/out/model.npz",
              "--policy-config", "/app/deploy/policy.json"]

  logger:
    <<: *ilosa
    command: ["ilosa", "logger", "--mode", "client", "--connect", "tcp/router:7447",
              "--out", "/out/session.mcap"]

  teacher:
    <<: *ilosa
    command: ["ilosa", "teleop", "--teacher", "--mode", "client", "--connect", "tcp/router:7447",
              "--task", "unplug", "--clock", "realtime"]
