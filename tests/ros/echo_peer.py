"""A separate-process peer for the interface test: echoes each mfdi_msgs message from
``/echo/in/<Type>`` to ``/echo/out/<Type>`` and serves ``/echo/evaluate`` (EvaluateModel),
answering ``values = 2·k + r`` (r: the row's realisation, 0 when none is given) so the caller
can check the round trip."""
from __future__ import annotations

import rclpy
from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents
from mfdi_msgs.srv import EvaluateModel
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

TYPES = (StatorCurrents, CompressedSignal, FaultEstimate)


class EchoPeer(Node):
    def __init__(self) -> None:
        super().__init__("echo_peer")
        self._pubs = {}
        self._subs = []
        for cls in TYPES:
            name = cls.__name__
            self._pubs[name] = self.create_publisher(cls, f"/echo/out/{name}", 10)
            self._subs.append(self.create_subscription(
                cls, f"/echo/in/{name}", lambda msg, n=name: self._pubs[n].publish(msg), 10))
        self._srv = self.create_service(EvaluateModel, "/echo/evaluate", self._evaluate)
        self.get_logger().info("echo peer ready")

    def _evaluate(self, request: EvaluateModel.Request, response: EvaluateModel.Response):
        reals = list(request.realisations)
        response.values = [2.0 * v + (float(reals[i // 7]) if reals else 0.0)
                           for i, v in enumerate(request.k)]
        response.elapsed_s = 0.0
        response.success = request.map_id == "test-map"
        response.message = "" if response.success else f"unknown map_id {request.map_id!r}"
        return response


def main() -> None:
    rclpy.init()
    node = EchoPeer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
