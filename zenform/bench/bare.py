"""The bare loop `zenform bench` compares the project with: the swarm's message pattern, nothing else.

One world process (a router-mode Zenoh session that the robots connect to, as
`zenform world --listen` is) publishes one small msgpack message per robot a
round on declared publishers and waits for one reply from each robot; each robot
(a client-mode process) answers every message it gets. No control law, no
physics, no validation, no recording: the floor the project's loop is measured
against. Same keys, same `zenoh_config`, same lease, same message size order.

    python -m zenform.bench.bare world --listen EP --robots N --rounds R --json FILE
    python -m zenform.bench.bare robot --id I --connect EP
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

import msgpack
import zenoh

from protocol.keys import Keys
from protocol.session import zenoh_config

from ..args import duration, integer

LEASE_MS = 1000


def _open(mode: str, listen: list[str], connect: list[str]) -> zenoh.Session:
    return zenoh.open(zenoh_config(mode=mode, listen=listen, connect=connect, lease_ms=LEASE_MS))


def robot(robot_id: int, connect: list[str], swarm: str) -> int:
    """A bare robot: answer every sense message with a fixed command (no law, no checks) until
    SIGTERM or SIGINT; its liveliness token says it is up."""
    keys = Keys(swarm)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = _open("client", [], connect)
    try:
        pub = session.declare_publisher(keys.cmd(robot_id), congestion_control=zenoh.CongestionControl.BLOCK)
        inc = f"{robot_id}.0"

        def on_sense(sample: zenoh.Sample) -> None:
            sense = msgpack.unpackb(sample.payload.to_bytes())
            pub.put(msgpack.packb({"v": 1, "tick": sense["tick"], "t_ns": sense["t_ns"], "u": [0.0, 0.0],
                                   "inc": inc}))

        # Kept in names: a Zenoh entity is undeclared when its Python object goes away.
        sub = session.declare_subscriber(keys.sense(robot_id), on_sense)
        token = session.liveliness().declare_token(keys.alive_robot(robot_id))
        stop.wait()
        del sub, token
    finally:
        session.close()
    return 0


def world(listen: list[str], n: int, rounds: int, swarm: str, json_path: str | None,
          start_timeout_s: float) -> int:
    """The bare world: wait for `n` robots, run `rounds` lockstep rounds (a sense message to each,
    then every reply) and write round rates and latencies as JSON; 1 if robots or replies are
    missing."""
    keys = Keys(swarm)
    session = _open("router", listen, [])
    lock = threading.Condition()
    alive: set[int] = set()
    state = {"tick": -1, "waiting": 0}
    latency_ms: list[float] = []
    sent_at = [0.0] * n
    try:
        pubs = [session.declare_publisher(keys.sense(i), congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(n)]

        def on_cmd(sample: zenoh.Sample) -> None:
            rid = int(str(sample.key_expr).rsplit("/", 2)[-2])
            cmd = msgpack.unpackb(sample.payload.to_bytes())
            now = time.monotonic()
            with lock:
                if cmd["tick"] == state["tick"]:
                    latency_ms.append((now - sent_at[rid]) * 1e3)
                    state["waiting"] -= 1
                    if state["waiting"] == 0:
                        lock.notify_all()

        def on_alive(sample: zenoh.Sample) -> None:
            rid = int(str(sample.key_expr).rsplit("/", 1)[-1])
            with lock:
                (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(rid)
                lock.notify_all()

        cmd_sub = session.declare_subscriber(keys.all_cmds, on_cmd)
        alive_sub = session.liveliness().declare_subscriber(f"{keys.ns}/alive/robot/*", on_alive, history=True)
        deadline = time.monotonic() + start_timeout_s
        with lock:
            while len(alive) < n:
                if not lock.wait(max(0.0, deadline - time.monotonic())) and time.monotonic() >= deadline:
                    print(f"zenform: error: {n - len(alive)} bare robots did not come up", file=sys.stderr)
                    return 1
        ready_unix = time.time()
        time.sleep(0.2)  # the robots' subscriptions are declared before their tokens; let routes settle
        payload_floats = [0.1] * 14  # the size of a sense message: target, next, prev, target velocity
        starts = []
        cpu0 = time.process_time()
        for k in range(rounds + 1):
            starts.append(time.monotonic())
            if k == rounds:
                break
            with lock:
                state["tick"], state["waiting"] = k, n
            for i in range(n):
                payload = msgpack.packb({"v": 1, "tick": k, "t_ns": k * 10_000_000, "rel": payload_floats})
                sent_at[i] = time.monotonic()
                pubs[i].put(payload)
            with lock:
                end = time.monotonic() + 5.0
                while state["waiting"] > 0:
                    if not lock.wait(max(0.0, end - time.monotonic())) and time.monotonic() >= end:
                        print(f"zenform: error: round {k}: {state['waiting']} replies missing", file=sys.stderr)
                        return 1
        loop_s = starts[-1] - starts[0]
        loop_cpu_s = time.process_time() - cpu0
        rounds_ms = [(b - a) * 1e3 for a, b in zip(starts[5:], starts[6:], strict=False)] or [loop_s * 1e3]
        out = {"robots": n, "ticks": rounds, "ready_unix": ready_unix, "loop_s": loop_s, "loop_cpu_s": loop_cpu_s,
               "rounds_per_s": rounds / loop_s if loop_s > 0 else None,
               "round_p50_ms": _pct(rounds_ms, 50), "round_p99_ms": _pct(rounds_ms, 99),
               "cmd_latency_p50_ms": _pct(latency_ms, 50), "cmd_latency_p99_ms": _pct(latency_ms, 99)}
        del cmd_sub, alive_sub
        text = json.dumps(out, indent=2) + "\n"
        if json_path:
            with open(json_path, "w") as f:
                f.write(text)
        else:
            sys.stdout.write(text)
        return 0
    finally:
        session.close()


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


def main(argv: list[str] | None = None) -> int:
    """`python -m zenform.bench.bare world|robot`: the bare loop's two roles, each its own process
    as `zenform bench` starts them."""
    p = argparse.ArgumentParser(prog="python -m zenform.bench.bare")
    sub = p.add_subparsers(dest="role", required=True)
    w = sub.add_parser("world")
    w.add_argument("--listen", action="append", required=True)
    w.add_argument("--robots", type=integer(1), required=True)
    w.add_argument("--rounds", type=integer(1), default=500)
    w.add_argument("--swarm", default="bench")
    w.add_argument("--json")
    w.add_argument("--start-timeout", type=duration(0, strict=True), default=120.0)
    r = sub.add_parser("robot")
    r.add_argument("--id", type=integer(0), required=True)
    r.add_argument("--connect", action="append", required=True)
    r.add_argument("--swarm", default="bench")
    args = p.parse_args(argv)
    if args.role == "world":
        return world(args.listen, args.robots, args.rounds, args.swarm, args.json, args.start_timeout)
    return robot(args.id, args.connect, args.swarm)


if __name__ == "__main__":
    sys.exit(main())
