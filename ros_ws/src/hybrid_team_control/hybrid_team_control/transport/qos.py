"""Backend-neutral QoS profiles with ROS 2 meaning, and their cyclonedds / rclpy forms.

`to_dds` follows rmw_cyclonedds_cpp's create_readwrite_qos (reliable with infinite blocking time,
transient-local with a matching durability service, automatic liveliness, no auto-dispose) and
adds XCDR1-only data representation.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QosProfile:
    reliability: str = "reliable"      # "reliable" | "best_effort"
    durability: str = "volatile"       # "volatile" | "transient_local"
    history: str = "keep_last"         # "keep_last" | "keep_all"
    depth: int = 10
    liveliness_lease: float | None = None   # s: automatic liveliness with this lease (None: infinite)

    def __post_init__(self):
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability {self.reliability!r}")
        if self.durability not in ("volatile", "transient_local"):
            raise ValueError(f"durability {self.durability!r}")
        if self.history not in ("keep_last", "keep_all"):
            raise ValueError(f"history {self.history!r}")
        if self.history == "keep_last" and self.depth < 1:
            raise ValueError(f"depth {self.depth} must be >= 1 for keep_last")
        lease = self.liveliness_lease
        if lease is not None and not (isinstance(lease, (int, float)) and 0 < lease < 1e6):
            raise ValueError(f"liveliness_lease {lease!r}: expected None (infinite) or seconds > 0")


STATE = QosProfile()                                                   # = rmw_qos_profile_default
LATCHED = QosProfile(durability="transient_local", depth=1)            # /formation/reference
CLOCK = QosProfile(reliability="best_effort", depth=1)                 # = rclcpp::ClockQoS (readers)
# Writers of the per-step streams (/clock, states, commands, diagnostics, injected terms) keep
# STREAM_DEPTH samples: a reader that stalls (the recorder: a GC pause, a slow disk, SIGSTOP) or
# whose socket dropped a burst is repaired from this history instead of losing the samples, for
# up to STREAM_DEPTH steps of stall (10 s of simulated time at 100 Hz; NOTES N38). A keep-last-10
# writer, the ROS 2 default, lost 60-160 samples per topic to a 1.5 s recorder stall (both
# backends) and one sample now and then on a loaded machine. Readers keep depth 10 (STATE).
STREAM_DEPTH = 1000
STREAM = QosProfile(depth=STREAM_DEPTH)
CLOCK_PUBLISHER = QosProfile(depth=STREAM_DEPTH)   # reliable: matches reliable and best-effort readers


def as_profile(qos) -> QosProfile:
    """QosProfile, an int depth (ROS 2 shorthand), or None (STATE)."""
    if qos is None:
        return STATE
    if isinstance(qos, QosProfile):
        return qos
    if isinstance(qos, int) and not isinstance(qos, bool):
        return QosProfile(depth=qos)
    raise TypeError(f"expected a transport.qos.QosProfile or a depth, got {qos!r}")


def to_dds(qos):
    """cyclonedds.qos.Qos for readers and writers."""
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration
    p = as_profile(qos)
    history = (Policy.History.KeepLast(p.depth) if p.history == "keep_last"
               else Policy.History.KeepAll)
    policies = [
        history,
        Policy.Reliability.Reliable(max_blocking_time=duration(infinite=True))
        if p.reliability == "reliable" else Policy.Reliability.BestEffort,
        Policy.Liveliness.Automatic(lease_duration=duration(infinite=True) if p.liveliness_lease is None
                                    else duration(seconds=p.liveliness_lease)),
        Policy.WriterDataLifecycle(autodispose=False),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    ]
    if p.durability == "transient_local":
        policies += [Policy.Durability.TransientLocal,
                     Policy.DurabilityService(cleanup_delay=0, history=history, max_samples=-1,
                                              max_instances=-1, max_samples_per_instance=-1)]
    else:
        policies.append(Policy.Durability.Volatile)
    return Qos(*policies)


def to_rclpy(qos):
    """rclpy.qos.QoSProfile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
    p = as_profile(qos)
    lease = {}
    if p.liveliness_lease is not None:
        from rclpy.duration import Duration
        lease = {"liveliness": LivelinessPolicy.AUTOMATIC,
                 "liveliness_lease_duration": Duration(nanoseconds=int(p.liveliness_lease * 1e9))}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST if p.history == "keep_last" else HistoryPolicy.KEEP_ALL,
        depth=p.depth,
        reliability=(ReliabilityPolicy.RELIABLE if p.reliability == "reliable"
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if p.durability == "transient_local"
                    else DurabilityPolicy.VOLATILE),
        **lease)
