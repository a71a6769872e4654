"""A robot on a real ROS 2 graph, for tests/test_ros.py and benchmarks/bench_ros_node.py (plain rclpy).

Replays a run (``--data run.npz``: ``t``, ``y`` (global-frame states), ``u`` (commanded torques)) as
``nav_msgs/msg/Odometry`` on /odom (twist in the body frame, header stamps ``--stamp0 + t``) and
``std_msgs/msg/Float64MultiArray`` on /wheel_commands, ``--speed`` times faster than real time; and listens to
/diagnostics, /fdi/residuals and /cmd_vel.  Writes what it heard to ``--out`` (JSON).

Usage: python _ros_robot.py --data run.npz --out heard.json [--speed 2] [--odom-only 0.2] [--silence 1.5]
       [--bad] [--wall-stamps] [--echo]
"""

import argparse
import json
import math
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


def stamp_of(t):
    sec = int(math.floor(t))
    return sec, int(round((t - sec) * 1e9)) % 1_000_000_000


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--speed", type=float, default=1.0, help="replay speed (stamps are those of the run)")
    ap.add_argument("--stamp0", type=float, default=1000.0)
    ap.add_argument("--odom-only", type=float, default=0.0, help="seconds of odometry before the first command")
    ap.add_argument("--silence", type=float, default=0.5, help="seconds to listen after the replay")
    ap.add_argument("--bad", action="store_true", help="also a NaN odometry and a 2-value command at mid-run")
    ap.add_argument("--wall-stamps", action="store_true", help="stamp with the wall clock (lag measurement)")
    ap.add_argument("--echo", action="store_true", help="also listen to /odom (the transport's own lag)")
    ap.add_argument("--wait", type=float, default=30.0, help="longest wait for the fdi node [s]")
    ap.add_argument("--joint-state", help="send the commands as sensor_msgs/JointState efforts, stamped, with these "
                    "joint names for wheels 1, 2, 3, listed in the message as wheels 2, 3, 1")
    a = ap.parse_args()
    d = np.load(a.data)
    t, y, u = d["t"], d["y"], d["u"]

    rclpy.init()
    robot = rclpy.create_node("robot")
    listener = rclpy.create_node("listener")
    odom_pub = robot.create_publisher(Odometry, "/odom", 100)
    joints = a.joint_state.split(",") if a.joint_state else None
    cmd_pub = robot.create_publisher(JointState if joints else Float64MultiArray, "/wheel_commands", 100)
    heard = {"diagnostics": [], "residuals": [], "cmd_vel": [], "sent": []}

    def on_diag(msg):
        heard["diagnostics"].append({
            "wall": time.time(), "stamp": msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,
            "status": [{"name": s.name, "level": s.level[0] if isinstance(s.level, bytes) else int(s.level),
                        "message": s.message, "hardware_id": s.hardware_id,
                        "values": {kv.key: kv.value for kv in s.values}} for s in msg.status]})

    listener.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    listener.create_subscription(Float64MultiArray, "/fdi/residuals",
                                 lambda m: heard["residuals"].append([time.time()] + list(m.data)), 1000)
    listener.create_subscription(TwistStamped, "/cmd_vel", lambda m: heard["cmd_vel"].append(
        {"wall": time.time(), "linear": [m.twist.linear.x, m.twist.linear.y, m.twist.linear.z],
         "angular": [m.twist.angular.x, m.twist.angular.y, m.twist.angular.z]}), 10)
    if a.echo:                                           # the transport alone: /odom back to this process
        heard["echo"] = []
        listener.create_subscription(Odometry, "/odom", lambda m: heard["echo"].append(
            [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, time.time()]), 1000)
    ex = SingleThreadedExecutor()
    ex.add_node(robot)
    ex.add_node(listener)

    deadline = time.time() + a.wait                      # the fdi node: subscribed, and its statuses heard
    while time.time() < deadline and not (robot.count_subscribers("/odom") and
                                           robot.count_subscribers("/wheel_commands") and heard["diagnostics"]):
        ex.spin_once(timeout_sec=0.05)
    if not heard["diagnostics"]:
        raise SystemExit("robot: no fdi node on the graph")

    def odom(k, stamp, nan=False):
        m = Odometry()
        m.header.stamp.sec, m.header.stamp.nanosec = stamp_of(stamp)
        m.header.frame_id, m.child_frame_id = "odom", "base_link"
        X, Y, phi, VX, VY, W = y[k]
        c, s = math.cos(phi), math.sin(phi)
        m.pose.pose.position.x, m.pose.pose.position.y = float(X), float(Y)
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(phi / 2), math.cos(phi / 2)
        m.twist.twist.linear.x = float("nan") if nan else c * VX + s * VY
        m.twist.twist.linear.y = -s * VX + c * VY
        m.twist.twist.angular.z = float(W)
        odom_pub.publish(m)

    def cmd(k, stamp, n=3):
        if joints:  # the message's own order need not be the wheels': rotated here, the node maps by name
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = stamp_of(stamp)
            order = [j for j in (1, 2, 0) if j < n]
            m.name = [joints[j] for j in order]
            m.effort = [float(u[k][j]) for j in order]
        else:
            m = Float64MultiArray()
            m.data = [float(v) for v in u[k][:n]]
        cmd_pub.publish(m)

    start = time.time()
    mid = t.size // 2
    for k in range(t.size):
        due = start + (t[k] - t[0]) / a.speed
        while True:
            left = due - time.time()
            if left <= 0:
                break
            ex.spin_once(timeout_sec=min(left, 0.01))
        stamp = time.time() if a.wall_stamps else a.stamp0 + t[k]
        if t[k] - t[0] >= a.odom_only:
            cmd(k, stamp)
        if a.bad and k == mid:
            odom(k, stamp, nan=True)
            cmd(k, stamp, 2)
            continue
        odom(k, stamp)
        heard["sent"].append([stamp, time.time()])
    end = time.time() + a.silence
    while time.time() < end:
        ex.spin_once(timeout_sec=0.02)
    with open(a.out, "w") as fh:
        json.dump(heard, fh)
    ex.shutdown()
    robot.destroy_node()
    listener.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
