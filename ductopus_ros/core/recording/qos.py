"""Offered QoS profiles as rosbag2 records them: the policy names Jazzy writes (metadata version
9), the rmw enum integers of older bags (version <= 8) and rmw's "infinite" duration.

Pure data, no YAML: the channel-metadata string is made and parsed in ``metadata``
(:func:`~ductopus_ros.core.recording.metadata.qos_yaml`, ``parse_qos_yaml``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

#: rmw's "infinite" duration as rosbag2 prints it (RMW_DURATION_INFINITE).
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807

HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
              "best_available")


@dataclass(frozen=True)
class QosTime:
    sec: int = INFINITE_SEC
    nsec: int = INFINITE_NSEC

    @classmethod
    def from_ns(cls, ns: int) -> "QosTime":
        if ns >= 2**63 - 1 or ns < 0:
            return cls()
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile as rosbag2 stores it (policy names as in ``rmw_qos_*_to_str``)."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: QosTime = QosTime(0, 0)
    lifespan: QosTime = QosTime(0, 0)
    liveliness: str = "automatic"
    liveliness_lease_duration: QosTime = QosTime(0, 0)
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, allowed in (("history", HISTORY), ("reliability", RELIABILITY),
                              ("durability", DURABILITY), ("liveliness", LIVELINESS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"QoS {name} {getattr(self, name)!r} is not one of {allowed}")

    def to_dict(self) -> dict[str, Any]:
        def t(x: QosTime) -> dict[str, int]:
            return {"sec": int(x.sec), "nsec": int(x.nsec)}
        return {
            "history": self.history, "depth": int(self.depth), "reliability": self.reliability,
            "durability": self.durability, "deadline": t(self.deadline), "lifespan": t(self.lifespan),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": t(self.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "QosProfile":
        """Parse a profile of metadata version 9 (names) or <= 8 (rmw enum integers)."""
        def pol(value: Any, names: tuple[str, ...]) -> str:
            # the tuples are in rmw's enum order, so an integer indexes them directly
            if isinstance(value, int):
                return names[value] if 0 <= value < len(names) else "unknown"
            return str(value).lower()

        def t(x: Any) -> QosTime:
            x = x or {}
            sec, nsec = int(x.get("sec", 0)), int(x.get("nsec", 0))
            # Foxy-era "infinite" spellings (Fast DDS, Cyclone, Connext) mean RMW_DURATION_INFINITE
            if (sec, nsec) in ((0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)) or \
                    sec * 1_000_000_000 + nsec >= 0x7FFFFFFFFFFFFFFF:
                return QosTime()
            return QosTime(sec, nsec)

        return cls(
            history=pol(d.get("history", "keep_last"), HISTORY),
            depth=int(d.get("depth", 0)),
            reliability=pol(d.get("reliability", "reliable"), RELIABILITY),
            durability=pol(d.get("durability", "volatile"), DURABILITY),
            deadline=t(d.get("deadline")), lifespan=t(d.get("lifespan")),
            liveliness=pol(d.get("liveliness", "automatic"), LIVELINESS),
            liveliness_lease_duration=t(d.get("liveliness_lease_duration")),
            avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
        )
