"""A service on the template whose build takes 1 s before it declares its control handler.

Used by ``test_alive_order.py``: the template must declare ``alive/<name>`` only after ``build``, so that a
request sent as soon as the token is seen finds the handler. It answers ``logger/ctl/metrics`` (a verb of the
contract; the service is named ``logger`` for it) and stops on SIGINT, or after 120 s at the latest.
"""

from __future__ import annotations

import threading
import time

from services.runtime import Plan, service_main

BUILD_S = 1.0


class Idle:
    def run(self, stop: threading.Event) -> None:
        stop.wait(120.0)


def prepare(_args, _stop: threading.Event) -> Plan:
    def build(node) -> Idle:
        time.sleep(BUILD_S)  # a slow start-up (a model to build, a device to open) before the handler exists
        node.serve(node.keys.logger_ctl("metrics"), lambda _request: {"built": True})
        return Idle()

    return Plan(build)


if __name__ == "__main__":
    raise SystemExit(service_main(None, name="logger", prog="slow_build_service", doc=__doc__,
                                  add_arguments=lambda _parser: None, prepare=prepare))
