"""A peer process for the interoperability tests (tests/test_interop.py), on either backend, or as
a bare Cyclone DDS participant configured exactly as rmw_cyclonedds_cpp (Jazzy) configures its
domain from the same ROS_* variables (the stand-in for a ROS 2 machine running rmw_cyclonedds_cpp,
which is not installable here).

    python tests/interop_peer.py pub|sub|idle rclpy|dds|rmw_cyclonedds SECONDS

pub: publishes an AgentState (step = n) on /interop/state every 20 ms for SECONDS.
sub: prints `GOT <n> <first step> <last step> <agent_id>` when 5 samples arrived or SECONDS passed.
idle: a node that only exists (takes a participant index) for SECONDS.
"""
import sys
import time


def rmw_cyclonedds_participant(domain_id: int):
    """A cyclonedds DomainParticipant on the configuration rmw_cyclonedds_cpp builds (its
    check_create_domain: ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS / ROS_LOCALHOST_ONLY),
    written out here independently of transport.node.discovery_config."""
    import os

    from cyclonedds.domain import Domain, DomainParticipant
    env = os.environ
    peers = [p for p in env.get("ROS_STATIC_PEERS", "").split(";") if p]
    rng = "LOCALHOST" if env.get("ROS_LOCALHOST_ONLY") == "1" else (env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or "SUBNET")
    local, static, no_mc = {"SUBNET": (False, True, False), "SYSTEM_DEFAULT": (False, False, False),
                            "LOCALHOST": (True, True, True), "OFF": (False, False, True)}[rng]
    config = ""
    if local or static or no_mc:
        config = "<CycloneDDS><Domain>"
        if no_mc:
            config += "<General><AllowMulticast>false</AllowMulticast></General>"
        if no_mc and not local and not static:
            config += f"<Discovery><ParticipantIndex>none</ParticipantIndex><Tag>ros_discovery_off_{os.getpid()}</Tag>"
        else:
            config += "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
        if (static and peers) or local:
            config += "<Peers>" + ('<Peer address="localhost"/>' if local else "")
            config += "".join(f'<Peer address="{p}"/>' for p in peers) + "</Peers>"
        config += "</Discovery></Domain></CycloneDDS>,"
    config += env.get("CYCLONEDDS_URI", "")
    domain = Domain(domain_id, config) if config else None
    return domain, DomainParticipant(domain_id)


def main() -> int:
    role, backend, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    import os

    from hybrid_team_control.transport import idl, qos
    did = int(os.environ["ROS_DOMAIN_ID"])
    if backend == "rmw_cyclonedds":
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from hybrid_team_control.transport import msg_defs
        _domain, dp = rmw_cyclonedds_participant(did)
        T = idl.message_type("hybrid_team_msgs/msg/AgentState")
        topic = Topic(dp, msg_defs.dds_topic_name("/interop/state"), T)
        if role == "pub":
            w = DataWriter(dp, topic, qos.to_dds(qos.STATE))
            end = time.monotonic() + seconds
            n = 0
            while time.monotonic() < end:
                w.write(T(agent_id="peer/rmw_cyclonedds", step=n, state=[float(n)] * 6))
                n += 1
                time.sleep(0.02)
            return 0
        r = DataReader(dp, topic, qos.to_dds(qos.STATE))
        got, end = [], time.monotonic() + seconds
        while len(got) < 5 and time.monotonic() < end:
            got += [s for s in r.take(10) if hasattr(s, "step")]
            time.sleep(0.01)
        first = got[0].step if got else -1
        print(f"GOT {len(got)} {first} {got[-1].step if got else -1} {got[0].agent_id if got else '-'}", flush=True)
        return 0

    from hybrid_team_control.transport import create_node
    from hybrid_team_control.transport.node import shutdown
    node = create_node(f"interop_{role}", backend=backend, args=[])
    try:
        if role == "idle":
            node.wait_for(lambda: False, seconds)
            return 0
        if role == "pub":
            M = node.message_type("hybrid_team_msgs/msg/AgentState")
            pub = node.create_publisher("hybrid_team_msgs/msg/AgentState", "/interop/state", qos.STATE)
            end = time.monotonic() + seconds
            n = 0
            while time.monotonic() < end and node.ok():
                pub.publish(M(agent_id=f"peer/{backend}", step=n, state=[float(n)] * 6))
                n += 1
                node.spin_once(0.02)
            return 0
        got = []
        node.create_subscription("hybrid_team_msgs/msg/AgentState", "/interop/state", got.append, qos.STATE)
        node.wait_for(lambda: len(got) >= 5, seconds)
        first = got[0].step if got else -1
        print(f"GOT {len(got)} {first} {got[-1].step if got else -1} {got[0].agent_id if got else '-'}", flush=True)
        return 0
    finally:
        node.destroy()
        shutdown()


if __name__ == "__main__":
    sys.exit(main())
