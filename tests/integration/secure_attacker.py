"""A compromised robot for the secure-mode tests: valid credentials, another robot's command key.

`ZENFORM_ATTACK_SWARM=S python -m tests.integration.secure_attacker ENDPOINT ATTACKER VICTIM [--secure DIR]`
(the swarm is not on the command line, so the tests' "no process of the run outlived it"
check, which looks for the swarm name, does not count it as one of the run's)
listens to the attacker's own sensing (which the ACL allows it) to learn each tick, and
answers every tick first with a forged command for the victim: the victim's own
incarnation (`"<victim>.0"`, easy to guess) and a large velocity. It uses a bare
`session.put`, which always goes to the router, so nothing is filtered at the source and
only the router's access control can stop it. Prints `sent N` lines as it goes.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading

import zenoh

from protocol import Cmd, Keys, Sense, open_session, zenoh_config
from protocol.secure import SecureProfile, robot_identity


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("endpoint")
    p.add_argument("attacker", type=int)
    p.add_argument("victim", type=int)
    p.add_argument("--secure")
    args = p.parse_args()
    swarm = os.environ["ZENFORM_ATTACK_SWARM"]
    keys = Keys(swarm)
    profile = SecureProfile.load(args.secure, robot_identity(args.attacker), swarm) if args.secure else None
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(zenoh_config(connect=[args.endpoint], secure=profile))
    sent = 0
    lock = threading.Lock()
    victim_key = keys.cmd(args.victim)

    def on_sense(sample: zenoh.Sample) -> None:
        nonlocal sent
        sense = Sense.decode(sample.payload.to_bytes())
        session.put(victim_key, Cmd(sense.tick, sense.t_ns, (50.0, -50.0), f"{args.victim}.0").encode())
        with lock:
            sent += 1
            if sent % 10 == 1:
                print(f"sent {sent}", flush=True)

    sub = session.declare_subscriber(keys.sense(args.attacker), on_sense)
    print("connected", flush=True)
    stop.wait()
    sub.undeclare()
    print(f"sent {sent}", flush=True)
    session.close()


if __name__ == "__main__":
    main()
