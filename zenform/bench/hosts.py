"""`zenform bench --only hosts`: what a swarm costs each host, in Linux network namespaces.

One namespace is the world's host (its router, the world, the recorder) and each of the others
a robot host (its own router linked to the world's, and its share of the robots, started by
`zenform robots`), all on one bridge in a namespace of its own (the "switch"), so that nothing
touches the machine's network and every byte a host sends or receives crosses one switch port
that can be counted. Each count of hosts runs three cases, lockstep with the recorder:

- `world`: the world computes and sends every robot's sensing;
- `relays`: a sensing relay on each robot host computes its robots' sensing from the world
  state (the recorder still logs sensing, so every relayed message crosses back to it);
- `relays-skip`: the same with `zenform record --skip-sensing`.

For each case: rounds/s; packets and bytes per tick through each robot host's port and the
world host's; CPU per robot-step on the robot hosts (every process of the namespace: router,
supervisor, robots, relay) and per tick on the world's host (the world's own loop, and the
whole namespace), taken while the loop ran. The same machine's two cores run every host, so
CPU is the figure that carries over to real hosts, and rounds/s is not.

Needs root (CAP_NET_ADMIN) and `ip`; without them the section is skipped with a note.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
import uuid
from pathlib import Path

from protocol.errors import BadInput, ZenformError

from .common import cpu_s, scenario_toml

CASES = ("world", "relays", "relays-skip")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


class Net:
    """Namespaces `<tag>-<host>` on a bridge in `<tag>-sw`, host i at 10.213.<subnet>.<i + 1>/24."""

    def __init__(self, hosts: tuple[str, ...]) -> None:
        self.hosts = hosts
        self.tag = "zf" + uuid.uuid4().hex[:5]
        self.subnet = 10 + int(self.tag[2:], 16) % 200
        self.ns = {h: f"{self.tag}-{h}" for h in hosts}
        self.switch = f"{self.tag}-sw"
        self.addr = {h: f"10.213.{self.subnet}.{i + 1}" for i, h in enumerate(hosts)}
        self.made: list[str] = []

    def up(self) -> None:
        """Make the namespaces, the bridge and a veth pair a host (CalledProcessError if refused)."""
        for ns in (self.switch, *self.ns.values()):
            _ip("netns", "add", ns)
            self.made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for h, ns in self.ns.items():
            # Created inside the switch namespace, then one end moved to the host: no interface
            # ever appears in the machine's own namespace.
            _ip("-n", self.switch, "link", "add", f"p-{h}", "type", "veth", "peer", "name", "eth0")
            _ip("-n", self.switch, "link", "set", "eth0", "netns", ns)
            _ip("-n", self.switch, "link", "set", f"p-{h}", "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")

    def link(self, host: str, up: bool) -> None:
        """Take host's switch port down (a partition) or up again."""
        _ip("-n", self.switch, "link", "set", f"p-{host}", "up" if up else "down")

    def counters(self, host: str) -> tuple[int, int]:
        """(packets, bytes) through host's switch port, both directions."""
        out = subprocess.run(["ip", "-n", self.switch, "-j", "-s", "link", "show", f"p-{host}"],
                             check=True, capture_output=True, text=True).stdout
        st = json.loads(out)[0]["stats64"]
        return st["rx"]["packets"] + st["tx"]["packets"], st["rx"]["bytes"] + st["tx"]["bytes"]

    def inode(self, host: str) -> int:
        """The network namespace's inode, as /proc/<pid>/ns/net names it."""
        return os.stat(f"/run/netns/{self.ns[host]}").st_ino

    def down(self) -> None:
        """Delete every namespace made (their veths go with them); never raises."""
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self.made.clear()


def missing() -> str | None:
    """Why namespaces cannot be made here (None when they can)."""
    if os.geteuid() != 0:
        return "the hosts section was skipped: network namespaces need root (CAP_NET_ADMIN)"
    if shutil.which("ip") is None:
        return "the hosts section was skipped: no `ip` command (iproute2)"
    return None


def _namespace_cpu(inodes: dict[str, int]) -> dict[str, float]:
    """CPU seconds of every live process, summed per network namespace (by its inode)."""
    wanted = {f"net:[{ino}]": h for h, ino in inodes.items()}
    out = dict.fromkeys(inodes, 0.0)
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            host = wanted.get(os.readlink(f"/proc/{pid}/ns/net"))
        except OSError:
            continue
        if host is not None:
            out[host] += cpu_s(int(pid)) or 0.0
    return out


class _Sampler:
    """Each namespace's CPU every `period_s`, so that what the loop itself cost can be cut out."""

    def __init__(self, inodes: dict[str, int], period_s: float = 0.1) -> None:
        self.inodes, self.period_s = inodes, period_s
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.time(), _namespace_cpu(self.inodes)))
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def between(self, start: float, end: float) -> tuple[dict[str, float], float] | None:
        """(CPU seconds per namespace, wall seconds) from the first sample at or after `start` to the
        last at or before `end`. Processes that exit in between would be missed: none does."""
        inside = [s for s in self.samples if start <= s[0] <= end]
        if len(inside) < 2:
            return None
        (t0, a), (t1, b) = inside[0], inside[-1]
        return {h: b[h] - a[h] for h in a}, t1 - t0


def _split(n: int, hosts: list[str]) -> dict[str, tuple[int, int]]:
    """(first id, count) of each robot host's robots, as even as they go."""
    out, start = {}, 0
    for i, h in enumerate(hosts):
        count = n // len(hosts) + (i < n % len(hosts))
        out[h] = (start, count)
        start += count
    return out


def _one(out: Path, net: Net, robot_hosts: list[str], n: int, rounds: int, case: str, swarm: str) -> dict:
    """One lockstep run of `case` across the namespaces; its figures."""
    from ..host.children import Children, zenform_argv
    from ..host.topology import LEASE_MS

    lease = ["--lease-ms", str(LEASE_MS)]
    tag = f"h{len(robot_hosts)}-n{n}-{case}"
    logs = out / f"{tag}.logs"
    children = Children(logs)
    scenario = out / f"{tag}.toml"
    scenario.write_text(scenario_toml(f"bench-{tag}", n, "lockstep", 100.0, rounds / 100.0))
    timing_path = out / f"{tag}.timing.json"
    timing_path.unlink(missing_ok=True)
    ep = {h: f"tcp/{net.addr[h]}:7447" for h in net.hosts}

    def start(host: str, name: str, *args: str) -> None:
        children.start(name, ["ip", "netns", "exec", net.ns[host], *zenform_argv(*args)])

    ids = _split(n, robot_hosts)
    relay = case != "world"
    try:
        start("w", "router-w", "router", "--listen", ep["w"], *lease)
        for h in robot_hosts:
            start(h, f"router-{h}", "router", "--listen", ep[h], "--connect", ep["w"], *lease)
        start("w", "recorder", "record", "--connect", ep["w"], "--swarm", swarm, *lease, "-o", str(out / f"{tag}.mcap"),
              *(["--skip-sensing"] if case == "relays-skip" else []))
        for h in robot_hosts:
            first, count = ids[h]
            start(h, f"robots-{h}", "robots", "--ids", f"{first}-{first + count - 1}", "--connect", ep[h], "--swarm", swarm, *lease,
                  *(["--relay", "--relay-name", f"host-{h}"] if relay else []), "--log-dir", str(logs / f"robots-{h}"))
        time.sleep(1.0)  # the routers' links settle before what crosses them is counted
        sampler = _Sampler({h: net.inode(h) for h in net.hosts})
        before = {h: net.counters(h) for h in net.hosts}
        start("w", "world", "world", str(scenario), "--connect", ep["w"], "--swarm", swarm, *lease, "--wait-recorder",
              "--timing-json", str(timing_path), *(["--relays", str(len(robot_hosts))] if relay else []))
        world = children.procs["world"]
        try:
            code = world.wait(240 + rounds)
        except subprocess.TimeoutExpired:
            raise ZenformError(f"bench: the world of {tag} did not finish; logs in {logs}") from None
        after = {h: net.counters(h) for h in net.hosts}
        sampler.stop()
        if code != 0:
            raise ZenformError(f"bench: the world of {tag} failed ({children.last_line('world') or code}); "
                               f"logs in {logs}")
    finally:
        children.close()
    timing = json.loads(timing_path.read_text())
    ticks = max(1, timing["ticks"])
    traffic = {h: ((after[h][0] - before[h][0]) / ticks, (after[h][1] - before[h][1]) / ticks) for h in net.hosts}
    row: dict = {"hosts": len(robot_hosts), "robots": n, "case": case, "ticks": timing["ticks"],
                 "rounds_per_s": timing["rounds_per_s"],
                 "world_cpu_ms_per_tick": timing["loop_cpu_s"] * 1e3 / ticks,
                 "packets_per_tick": {h: t[0] for h, t in traffic.items()},
                 "bytes_per_tick": {h: t[1] for h, t in traffic.items()}}
    # From a little into the loop (start-up's last work left out) to its end, scaled to rounds.
    used = sampler.between(timing["ready_unix"] + min(0.3, timing["loop_s"] / 4), timing["ready_unix"] + timing["loop_s"])
    rate = timing["ticks"] / timing["loop_s"] if timing["loop_s"] > 0 else 0.0
    if used is not None and rate > 0 and used[1] > 0:
        cpu, wall = used
        per_tick = {h: cpu[h] / (wall * rate) for h in cpu}
        row["world_host_cpu_ms_per_tick"] = per_tick["w"] * 1e3
        row["robot_host_cpu_us_per_robot_step"] = {
            h: per_tick[h] * 1e6 / ids[h][1] for h in robot_hosts}
    robot_traffic = [traffic[h] for h in robot_hosts]
    row["robot_host_packets_per_tick_mean"] = sum(t[0] for t in robot_traffic) / len(robot_traffic)
    row["robot_host_bytes_per_tick_mean"] = sum(t[1] for t in robot_traffic) / len(robot_traffic)
    return row


def check(host_counts: list[int], counts: list[int]) -> None:
    """Refuse, before anything runs, robot counts that leave a robot host empty."""
    if min(counts) < max(host_counts):
        raise BadInput(f"bench: --hosts-robots {min(counts)} cannot fill --hosts {max(host_counts)}: "
                           f"each robot host needs a robot at least")


def measure(out: Path, host_counts: list[int], counts: list[int], rounds: int, note) -> list[dict]:
    """Every count of robot hosts, each in its own set of namespaces, and in each every robot count
    and the three cases."""
    check(host_counts, counts)
    rows = []
    for count in host_counts:
        robot_hosts = [f"r{i}" for i in range(count)]
        net = Net(("w", *robot_hosts))
        try:
            try:
                net.up()
            except (subprocess.CalledProcessError, OSError) as err:
                raise ZenformError(f"bench: cannot make network namespaces: "
                                   f"{(getattr(err, 'stderr', '') or str(err)).strip()}") from None
            for n in counts:
                for case in CASES:
                    note(f"{count} robot hosts, {n} robots, {rounds} rounds: sensing from the "
                         f"{case.replace('-', ', ')}")
                    swarm = f"bench{os.getpid()}h{count}n{n}{case.replace('-', '')}"
                    rows.append({**_one(out, net, robot_hosts, n, rounds, case, swarm), "namespaces": net.tag})
        finally:
            net.down()
    return rows


def lines(rows: list[dict]) -> list[str]:
    """The section's table: one row per count of hosts and case."""
    from .peers import figure as f

    out = ["", "hosts in network namespaces (one world host: router, world, recorder; robot hosts: a router and "
               "their robots each), lockstep with the recorder; per tick, through a robot host's port (mean) and "
               "the world host's",
           f"{'hosts':>5} {'N':>4} {'sensing from':>12} {'rounds/s':>9} {'robot host pkts':>15} {'B':>7} "
           f"{'world host pkts':>15} {'B':>8} {'world ms':>8} {'world host ms':>13} {'us/robot-step':>13}"]
    for r in rows:
        steps = r.get("robot_host_cpu_us_per_robot_step") or {}
        out.append(f"{r['hosts']:>5} {r['robots']:>4} {r['case']:>12} {f(r['rounds_per_s']):>9} "
                   f"{f(r['robot_host_packets_per_tick_mean'], '.1f'):>15} {f(r['robot_host_bytes_per_tick_mean']):>7} "
                   f"{f(r['packets_per_tick']['w'], '.1f'):>15} {f(r['bytes_per_tick']['w']):>8} "
                   f"{f(r['world_cpu_ms_per_tick'], '.2f'):>8} {f(r.get('world_host_cpu_ms_per_tick'), '.2f'):>13} "
                   f"{f(sum(steps.values()) / len(steps) if steps else None):>13}")
    return out


__all__ = ["CASES", "Net", "check", "lines", "measure", "missing"]
