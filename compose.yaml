# ILoSA as one container per service plus a Zenoh router, for deployments across machines.
# Authenticated: every container joins as its own mTLS identity (deploy/zenoh/<identity>.mtls.json5)
# and the router admits only certificates of the project's CA and filters every message by the
# sender's certificate (the ACL in services/identity.py). First, once, on the host:
#   ilosa keys init --out keys      # CA, certificates, keys (keep the folder private; not in the image)
# then `docker compose build` and `docker compose up`. To put the plant on the robot's PC, run the
# plant's command there with `--connect tls/<router-host>:7447` and its keys (see README, "Across two
# machines"). tests/services/test_compose.py runs each command below as a local process on loopback.

# Every container runs as the host user who ran `ilosa keys init` (it makes ./keys mode 700 and each key 600,
# owned by that user): the containers read the keys, no other user of the host does, and ./out belongs to
# that user too. Before `docker compose up`: export ILOSA_UID=$$(id -u) ILOSA_GID=$$(id -g)
x-user: &user "${ILOSA_UID:?set ILOSA_UID to the owner of ./keys (id -u)}:${ILOSA_GID:?set ILOSA_GID (id -g)}"

x-ilosa: &ilosa
  build: .
  image: ilosa:0.1
  user: *user
  environment:
    MUJOCO_GL: egl
    HOME: /tmp  # the host user has no home in the image; matplotlib and friends write their caches there
  volumes:
    - ./out:/out
    - ./keys:/keys:ro
  depends_on:
    - router

services:
  router:
    build: .
    image: ilosa:0.1
    user: *user
    command: ["ilosa", "router", "--listen", "tls/0.0.0.0:7447",
              "--zenoh-config", "/app/deploy/zenoh/router.mtls.json5"]
    volumes:
      - ./keys:/keys:ro
    ports:
      - "7447:7447"

  plant:
    <<: *ilosa
    command: ["ilosa", "plant", "--mode", "client", "--connect", "tls/router:7447",
              "--zenoh-config", "/app/deploy/zenoh/plant.mtls.json5", "--data-dir", "/out",
              "--scene", "unplug", "--clock", "realtime", "--rate", "100"]

  policy:
    <<: *ilosa
    command: ["ilosa", "policy", "--mode", "client", "--connect", "tls/router:7447",
              "--zenoh-config", "/app/deploy/zenoh/policy.mtls.json5", "--data-dir", "/out",
              "--clock", "realtime", "--rate", "100", "--model", "/out/model.npz",
              "--policy-config", "/app/deploy/policy.json"]

  logger:
    <<: *ilosa
    command: ["ilosa", "logger", "--mode", "client", "--connect", "tls/router:7447",
              "--zenoh-config", "/app/deploy/zenoh/logger.mtls.json5", "--out", "/out/session.mcap"]

  teacher:
    <<: *ilosa
    command: ["ilosa", "teleop", "--teacher", "--mode", "client", "--connect", "tls/router:7447",
              "--zenoh-config", "/app/deploy/zenoh/teleop.mtls.json5", "--task", "unplug", "--clock", "realtime"]

  # Foxglove live: open ws://localhost:8765 in Foxglove (Open connection > Foxglove WebSocket). Published on the
  # host's loopback only; the container serves on all its addresses so that Docker's port forward reaches it, and
  # the gate (services/foxglove/gate.py) still accepts only loopback Host names and local pages (--allow-origin adds one)
  viz:
    <<: *ilosa
    command: ["ilosa", "viz", "--mode", "client", "--connect", "tls/router:7447",
              "--zenoh-config", "/app/deploy/zenoh/viz.mtls.json5", "--host", "0.0.0.0", "--port", "8765"]
    ports:
      - "127.0.0.1:8765:8765"
