"""A second OS process for the ROS tests: `python ros_peer.py ROLE [ARGS]` (domain from ROS_DOMAIN_ID)."""

import json
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node

from dmarl_msgs_py import qos, ros
from dmarl_msgs_py.grid import cell_to_pose, grid_to_msg, stamp_of


def wait_matched(pub, timeout=15.0):
    end = time.monotonic() + timeout
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    if pub.get_subscription_count() == 0:
        sys.exit("no subscriber matched")


def observe(node: Node, names: list[str], topic_list: list[str], seconds: float) -> dict:
    """What an outsider sees of a running deployment: node names, each named node's declared parameters
    (through its list_parameters service) and whether messages arrive on each topic."""
    from rcl_interfaces.msg import Log
    from rcl_interfaces.srv import ListParameters
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile
    from rosgraph_msgs.msg import Clock

    types = {"/clock": Clock, "/rosout": Log}
    got: dict[str, int] = {t: 0 for t in topic_list}
    for t in topic_list:
        msg_type = types.get(t, PoseStamped if t.endswith("/pose") else OccupancyGrid)
        profile = qos.MAP if t == "/map" else qos.DEFAULT
        if t == "/rosout":  # rosout is published transient-local with a deep queue
            profile = QoSProfile(depth=100, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(msg_type, t, lambda _m, t=t: got.__setitem__(t, got[t] + 1), profile)
    executor = ros.executor_for(node)
    end = time.monotonic() + seconds
    seen: set[str] = set()  # every node seen at any time (agents leave when the run ends)
    params: dict[str, list[str]] = {}
    while time.monotonic() < end and (len(params) < len(names) or min(got.values()) == 0):
        executor.spin_once(timeout_sec=0.05)
        seen |= {ns.rstrip("/") + "/" + n for n, ns in node.get_node_names_and_namespaces()}
        for full in names:
            if full in seen and full not in params:
                client = node.create_client(ListParameters, f"{full}/list_parameters")
                if client.wait_for_service(timeout_sec=2.0):
                    future = client.call_async(ListParameters.Request())
                    executor.spin_until_future_complete(future, timeout_sec=5.0)
                    if future.result() is not None:
                        params[full] = sorted(future.result().result.names)
    return {"nodes": sorted(seen), "parameters": params, "received": got}


def main() -> None:
    role = sys.argv[1]
    context = ros.init(None)
    node = Node(f"peer_{role.replace('-', '_')}", context=context)  # a node name takes no "-"
    if role == "maps":  # publish N maps whose cell (0, 0) carries the index mod 3
        count = int(sys.argv[2])
        pub = node.create_publisher(OccupancyGrid, "/probe/map", qos.DEFAULT)
        wait_matched(pub)
        for i in range(count):
            pub.publish(grid_to_msg(np.full((50, 50), i % 3, dtype=np.int8), stamp=stamp_of(i)))
            time.sleep(0.002)
        time.sleep(1.0)
    elif role == "latched":  # transient-local maps, then stay alive for late joiners
        pub = node.create_publisher(OccupancyGrid, "/probe/latched", qos.MAP)
        for i in range(3):
            pub.publish(grid_to_msg(np.full((4, 5), i, dtype=np.int8), stamp=stamp_of(i)))
        print("published", flush=True)
        time.sleep(float(sys.argv[2]))
    elif role == "hostile":  # well-typed but malformed messages, then one good message each
        grids = node.create_publisher(OccupancyGrid, "/probe/map", qos.DEFAULT)
        poses = node.create_publisher(PoseStamped, "/probe/pose", qos.DEFAULT)
        wait_matched(grids)
        wait_matched(poses)
        for width, height, cells in ((4, 3, 11), (4, 3, 0), (5, 3, 12)):  # size mismatches
            bad = grid_to_msg(np.zeros((3, 4), np.int8))
            bad.info.width, bad.info.height, bad.data = width, height, [0] * cells
            grids.publish(bad)
        bad = grid_to_msg(np.zeros((3, 4), np.int8))
        bad.data = [0] * 11 + [101]
        grids.publish(bad)
        nan = cell_to_pose(1, 1, 0.5)
        nan.pose.position.x = float("nan")
        poses.publish(nan)
        time.sleep(0.2)
        grids.publish(grid_to_msg(np.zeros((3, 4), np.int8)))
        poses.publish(cell_to_pose(0, 1, 1.0))  # x = 1.5
        time.sleep(1.0)
    elif role == "forge-ready":  # SECONDS: a "ready" for every agent, again and again
        from std_msgs.msg import Int32MultiArray

        from dmarl_msgs_py import topics

        pubs = [node.create_publisher(Int32MultiArray, topics.action(k), qos.DEFAULT) for k in range(4)]
        end = time.monotonic() + float(sys.argv[2])
        while time.monotonic() < end:
            for k, pub in enumerate(pubs):
                pub.publish(topics.action_msg(topics.READY_STEP, k, 0))
            time.sleep(0.1)
    elif role == "forge-future":  # STEP SECONDS: once the run is at STEP, a status and agent 0's whole observation
        # for step 10⁶, a few times, then silence until SECONDS
        from std_msgs.msg import String

        from dmarl_msgs_py import topics
        from dmarl_msgs_py.grid import transmission_to_msg

        far = 10**6
        status = node.create_publisher(String, topics.STATUS, qos.MAP)
        own = {kind: node.create_publisher(t.msg_type, t.full_name(0), t.qos)
               for kind, t in topics.AGENT_TOPICS.items() if t.observation}
        print("attacking", flush=True)
        at = [-1]

        def on_status(msg) -> None:
            step = json.loads(msg.data).get("step", -1)
            if isinstance(step, int) and step < far:
                at[0] = max(at[0], step)

        node.create_subscription(String, topics.STATUS, on_status, qos.MAP)
        executor = ros.executor_for(node)
        while at[0] < int(sys.argv[2]):
            executor.spin_once(timeout_sec=0.1)
        grid = np.full((50, 50), 2, np.int8)
        grid[20:25, 20:25] = 0
        here = np.zeros((50, 50), np.int8)
        here[22, 22] = 1
        reach = np.zeros((50, 50), bool)
        reach[12:33, 12:33] = True
        for _ in range(3):
            status.publish(String(data=json.dumps({"step": far, "coverage": 0.5, "done": False})))
            time.sleep(0.1)
            own["local_map"].publish(grid_to_msg(grid, stamp=stamp_of(far)))
            own["transmission_map"].publish(transmission_to_msg(here, reach, stamp=stamp_of(far)))
            own["pose"].publish(cell_to_pose(22, 22, 0.5, stamp_of(far)))
            time.sleep(0.2)
        matched = {kind: pub.get_subscription_count() for kind, pub in own.items()}
        print(f"forged step {far} at step {at[0]}; subscribers {matched}", flush=True)  # what the test reports
        time.sleep(float(sys.argv[3]))
    elif role == "forge-done":  # SECONDS: well-formed "the run is over" statuses, latched like the simulator's,
        # beside a silent publisher on agent 0's action topic (a squatter)
        from std_msgs.msg import Int32MultiArray, String

        from dmarl_msgs_py import topics

        node.create_publisher(Int32MultiArray, topics.action(0), qos.DEFAULT)
        status = node.create_publisher(String, topics.STATUS, qos.MAP)
        print("attacking", flush=True)
        end = time.monotonic() + float(sys.argv[2])
        step = 0
        while time.monotonic() < end:
            status.publish(String(data=json.dumps({"step": 1000, "done": True})))
            status.publish(String(data=json.dumps({"step": step, "done": True, "success": True, "coverage": 0.95})))
            step += 1
            time.sleep(0.01)
    elif role == "spin":  # spin until SIGTERM, then leave cleanly
        stopper = ros.Stopper().install()
        executor = ros.executor_for(node)
        print("spinning", flush=True)
        while not stopper.stopping:
            executor.spin_once(timeout_sec=0.05)
        print("clean exit", flush=True)
    elif role == "status":  # print every /exploration_status as a line, until the run is done or SIGTERM
        from std_msgs.msg import String

        from dmarl_msgs_py import topics

        stopper = ros.Stopper().install()
        seen = []
        node.create_subscription(String, topics.STATUS, lambda m: seen.append(m.data), qos.MAP)
        executor = ros.executor_for(node)
        done = False
        while not (stopper.stopping or done):
            executor.spin_once(timeout_sec=0.05)
            for line in seen:
                print(line, flush=True)
                done = done or json.loads(line).get("done") is True
            seen.clear()
    elif role == "observe":  # NAMES TOPICS SECONDS (comma-separated lists)
        names, topic_list = sys.argv[2].split(","), sys.argv[3].split(",")
        print(json.dumps(observe(node, names, topic_list, float(sys.argv[4]))), flush=True)
    node.destroy_node()
    rclpy.shutdown(context=context)


if __name__ == "__main__":
    main()
