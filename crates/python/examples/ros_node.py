"""A sketch of a ROS 2 node that moves a camera with the agent (overt attention).

It subscribes to camera images (``sensor_msgs/Image``, ``rgb8`` or
``bgr8``, any size: resized to 32 x 32) and to the camera's orientation
(``geometry_msgs/Vector3``: x = pitch, y = yaw, degrees), calls
``aif_attention.Agent.step`` on every image and publishes the orientation
the camera should turn to (``geometry_msgs/Vector3``: the sensed
orientation plus ``dt`` times the action the agent returns), as the
reference implementation's agent node did for its camera controller.

    python crates/python/examples/ros_node.py --mode bottom-up --fast

Only ``main`` imports rclpy: ``image_to_array`` and ``AttentionController``
are plain Python, so they run (and are tested) without ROS.
"""

import argparse

import numpy as np

import aif_attention as aif

SIDE = 32


def image_to_array(height, width, encoding, step, data):
    """A ``sensor_msgs/Image`` (its fields) as the agent's image: float32
    ``(1, 3, 32, 32)``, channel-first RGB in [0, 1] (nearest-neighbour
    resize)."""
    if encoding not in ("rgb8", "bgr8"):
        raise ValueError(f"encoding must be rgb8 or bgr8, got {encoding}")
    rows = np.frombuffer(bytes(data), dtype=np.uint8).reshape(height, step)
    pixels = rows[:, : 3 * width].reshape(height, width, 3)
    if encoding == "bgr8":
        pixels = pixels[:, :, ::-1]
    r = (np.arange(SIDE) * height) // SIDE
    c = (np.arange(SIDE) * width) // SIDE
    small = pixels[r][:, c]
    return np.ascontiguousarray(small.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0


class AttentionController:
    """The agent between the topics: ``on_orientation`` keeps the camera
    sense, ``on_image`` steps the agent and returns the orientation to send."""

    def __init__(self, agent, mode="bottom-up"):
        if agent.batch != 1:
            raise ValueError("one camera: the agent's batch must be 1")
        self.agent = agent
        self.mode = mode
        self.camera = np.zeros((1, 2))
        self.cue = np.zeros((1, 3))
        self.started = False
        self.dt = agent.config["agent.dt"]

    def on_orientation(self, pitch_deg, yaw_deg):
        self.camera = np.array([[pitch_deg, yaw_deg]], dtype=np.float64)

    def on_image(self, height, width, encoding, step, data):
        """Returns the desired (pitch, yaw) in degrees."""
        image = image_to_array(height, width, encoding, step, data)
        if not self.started:
            self.agent.init(image, self.cue, self.camera)
            self.started = True
        action = self.agent.step(image, self.cue, self.camera, self.mode)
        desired = self.camera[0] + self.dt * action[0]
        return float(desired[0]), float(desired[1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", default="bottom-up", choices=["bottom-up", "top-down"])
    p.add_argument("--fast", action="store_true", help="the eighth-width VAE")
    args = p.parse_args(argv)

    import rclpy
    from geometry_msgs.msg import Vector3
    from rclpy.node import Node
    from sensor_msgs.msg import Image

    controller = AttentionController(aif.Agent(task="reach", fast=args.fast), args.mode)

    class AttentionNode(Node):
        def __init__(self):
            super().__init__("aif_attention")
            self.desired = self.create_publisher(Vector3, "camera/desired_orientation", 10)
            self.create_subscription(Vector3, "camera/orientation", self.orientation, 10)
            self.create_subscription(Image, "camera/image", self.image, 10)

        def orientation(self, msg):
            controller.on_orientation(msg.x, msg.y)

        def image(self, msg):
            pitch, yaw = controller.on_image(msg.height, msg.width, msg.encoding, msg.step, msg.data)
            self.desired.publish(Vector3(x=pitch, y=yaw, z=0.0))

    rclpy.init()
    node = AttentionNode()
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
