"""With no plant, the policy server still publishes its status (issue 32, the smaller holes).

A real policy server on 127.0.0.1 and no state at all: its ``policy/status`` arrives at ``--status`` rate by the
wall clock (the findings saw 0 in 4 s). Counted in messages, not seconds.
"""

from .procs import Inbox, Mesh, wait_alive


def test_the_policy_publishes_its_status_with_no_plant(model_file, tmp_path):
    mesh = Mesh(1)
    try:
        server = mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(model_file),
                            "--execute", "--no-journal", log=tmp_path / "policy.log")
        with mesh.node() as node:
            status = Inbox()
            node.subscribe(node.keys.policy_status, "policy_status", status)
            wait_alive(node, ["policy"], timeout=120)
            _, first = status.wait_for(lambda k, m: True, timeout=30)
            status.wait_for(lambda k, m: True, timeout=30, start=5)  # and it goes on
            assert first["mode"] == "executing" and first["n_points"] > 0, first
            assert server.poll() is None
    finally:
        mesh.stop()
