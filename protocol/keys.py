"""The key space, in one place: every key zenform puts or declares (docs/running.md, "The keys")."""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import BadInput

ROOT = "zenform"
_SWARM_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
# A robot id chunk: canonical ASCII decimal ("3", never "03", "٣" or "²", which str.isdigit
# accepts and int() then reads as 3 or refuses), short enough for int() on any input.
_ID_RE = re.compile(r"0|[1-9][0-9]{0,17}")


def check_swarm(name: str) -> str:
    """`name` itself if it is a valid swarm name (it becomes a key chunk); BadInput naming the rule if not."""
    if not _SWARM_RE.match(name):
        raise BadInput(
            f"swarm name {name!r}: expected 1-64 characters of letters, digits, '_' or '-'"
        )
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions under `zenform/<swarm>`."""

    swarm: str = "default"

    def __post_init__(self) -> None:
        check_swarm(self.swarm)

    @property
    def ns(self) -> str:
        """`zenform/<swarm>`: the prefix of every key of this swarm."""
        return f"{ROOT}/{self.swarm}"

    @property
    def all(self) -> str:
        """`<ns>/**`: every key of this swarm (what the recorder subscribes to)."""
        return f"{self.ns}/**"

    def sense(self, robot: int) -> str:
        """Where the world (or a relay) puts robot `robot`'s sensing, once a tick."""
        return f"{self.ns}/robot/{robot}/sense"

    def goal(self, robot: int) -> str:
        """Where the world puts robot `robot`'s goal and answers its goal query."""
        return f"{self.ns}/robot/{robot}/goal"

    def cmd(self, robot: int) -> str:
        """Where robot `robot` puts its velocity command for the world."""
        return f"{self.ns}/robot/{robot}/cmd"

    @property
    def all_cmds(self) -> str:
        """Every robot's command key: what the world subscribes to."""
        return f"{self.ns}/robot/*/cmd"

    @property
    def all_goals(self) -> str:
        """Every robot's goal key: the world's goal queryable, and what monitors read."""
        return f"{self.ns}/robot/*/goal"

    def alive_robot(self, robot: int) -> str:
        """Robot `robot`'s liveliness token, held by its process while it runs."""
        return f"{self.ns}/alive/robot/{robot}"

    @property
    def alive_all(self) -> str:
        """Every liveliness token of this swarm: what the world and `zenform monitor` watch."""
        return f"{self.ns}/alive/**"

    @property
    def alive_recorder(self) -> str:
        """The recorder's liveliness token (a world told to wait for the recorder starts once it is up)."""
        return f"{self.ns}/alive/recorder"

    @property
    def alive_world(self) -> str:
        """The world's liveliness token (how `zenform monitor` knows the world is up)."""
        return f"{self.ns}/alive/world"

    def alive_relay(self, name: str) -> str:
        """The liveliness token of the sensing relay called `name` (the world counts them up before the run)."""
        return f"{self.ns}/alive/relay/{name}"

    @property
    def alive_relays(self) -> str:
        """The key expression of every relay's liveliness token."""
        return f"{self.ns}/alive/relay/*"

    def alive_host_robot(self, host: str, robot: int) -> str:
        """The token robot `robot` holds under the name of its host: how that host's relay learns its robots."""
        return f"{self.ns}/alive/host/{host}/{robot}"

    def alive_host(self, host: str) -> str:
        """The key expression of the tokens of every robot on host `host` (what its relay watches)."""
        return f"{self.ns}/alive/host/{host}/*"

    def host_robot_of(self, key: str) -> tuple[str, int] | None:
        """`<ns>/alive/host/<host>/<id>` -> (host, id); None for any other key."""
        prefix = self.ns + "/alive/host/"
        if not key.startswith(prefix):
            return None
        host, _, rid = key[len(prefix):].partition("/")
        if not _SWARM_RE.match(host) or not _ID_RE.fullmatch(rid):
            return None
        return host, int(rid)

    @property
    def world_sensing(self) -> str:
        """The world's queryable where a relay takes over robots' sensing, or hands it back, from a tick."""
        return f"{self.ns}/world/sensing"

    @property
    def slots(self) -> str:
        """The world's queryable that hands a free slot to a robot started with `--join`."""
        return f"{self.ns}/world/slots"

    @property
    def world_faults(self) -> str:
        """The world's queryable that takes faults for a running swarm (`zenform chaos`)."""
        return f"{self.ns}/world/faults"

    @property
    def fault_announcements(self) -> str:
        """Where the world announces each process fault's start and end, once (a FaultAnnouncement),
        and answers a query with those still waiting for someone to carry them out (history)."""
        return f"{self.ns}/world/announcements"

    @property
    def fault_acks(self) -> str:
        """Where whoever carried out a process fault for a robot acknowledges it (a FaultAck)."""
        return f"{self.ns}/world/acks"

    def robot_report(self, robot: int) -> str:
        """Where a robot process says who it is (a RobotReport: slot, pid, host, incarnation), put
        once it holds the slot and answered to a query."""
        return f"{self.ns}/robot/{robot}/process"

    @property
    def robot_reports(self) -> str:
        """Every robot's RobotReport (a supervisor's subscription, `zenform chaos`'s query)."""
        return f"{self.ns}/robot/*/process"

    def babble_report(self, robot: int) -> str:
        """Where a babbler for slot `robot` puts its count as it exits (a BabbleReport)."""
        return f"{self.ns}/robot/{robot}/babbled"

    @property
    def babble_reports(self) -> str:
        """Every babbler's BabbleReport."""
        return f"{self.ns}/robot/*/babbled"

    @property
    def world_scenario(self) -> str:
        """The world's queryable that answers with the running scenario (JSON), for relays."""
        return f"{self.ns}/world/scenario"

    @property
    def world_state(self) -> str:
        """Where the world puts its truth (positions, velocities, liveness) once a tick."""
        return f"{self.ns}/world/state"

    @property
    def events(self) -> str:
        """Where every process puts its events (faults, losses, rejections) for the log."""
        return f"{self.ns}/events"

    def robot_of(self, key: str) -> tuple[int, str] | None:
        """`<ns>/robot/<id>/<leaf>` -> (id, leaf); `<ns>/alive/robot/<id>` -> (id, "alive")."""
        prefix = self.ns + "/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix):].split("/")
        if len(parts) == 3 and parts[0] == "robot" and _ID_RE.fullmatch(parts[1]):
            return int(parts[1]), parts[2]
        if len(parts) == 3 and parts[0] == "alive" and parts[1] == "robot" and _ID_RE.fullmatch(parts[2]):
            return int(parts[2]), "alive"
        return None

    def message_type_of(self, key: str) -> str | None:
        """The message type a key carries (for recording and decoding), or None."""
        rk = self.robot_of(key)
        if rk is not None:
            return {"sense": "sense", "goal": "goal", "cmd": "cmd", "process": "robot_report",
                    "babbled": "babble_report"}.get(rk[1])
        if key == self.world_state:
            return "world_state"
        if key == self.fault_announcements:
            return "fault_announcement"
        if key == self.fault_acks:
            return "fault_ack"
        if key == self.events:
            return "event"
        return None


def message_type_of_topic(topic: str) -> str | None:
    """Like Keys.message_type_of, for a key of any swarm (used on logs)."""
    parts = topic.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    return Keys(parts[1]).message_type_of(topic) if _SWARM_RE.match(parts[1]) else None
