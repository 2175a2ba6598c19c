"""Robot slots: which OS process holds each slot, and who may take a free one.

Slot i is robot i of the scenario. A process takes a slot when it asks for the slot's
goal; the world then grants it the slot's next incarnation (`"3.0"`, then `"3.1"` after a
restart), and applies commands on the slot only from that incarnation, so a babbling or
stale process cannot move another robot. `zenform robot --join` first claims the lowest
slot with no live process, no pending claim and no process granted it that has yet to show
its liveliness token. Liveliness tokens say which slots are alive.

One process a slot, between joiners and fixed ids alike: a joiner is never handed a slot
that a process started with `--id` has just been granted, and a process asking for a slot
by id while a joiner's claim on it stands is refused (the world's reply is a Zenoh reply
error carrying a `protocol.control.GoalRefusal`, and the robot exits with one line and code 2: two processes behind one slot's liveliness
token would hide either one's loss). A second process asking for a slot by id is a restart:
it takes the slot over, as before. Not thread-safe: the world calls it under its lock.
"""

from __future__ import annotations

import numpy as np

from protocol.control import Refusal, SlotGrant

JOIN_CLAIM_S = 10.0  # a join claim, or a grant, not followed by the process's liveliness token expires


def query_params(params: str) -> dict[str, str]:
    """`a=1;b=2` (a Zenoh selector's parameters) as a dict; the last value of a repeated name wins."""
    return dict(p.partition("=")[::2] for p in params.split(";") if p)


class Slots:
    """Slot holders, their incarnations, goals delivered, liveliness and join claims."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.alive = np.zeros(n, dtype=bool)  # liveliness as seen on the bus
        self.goal_delivered = np.zeros(n, dtype=bool)
        self.incarnation: dict[int, str] = {}  # the process that holds each slot
        self._grants: dict[int, int] = {}  # processes that took each slot so far
        self._granted: dict[tuple[int, str], str] = {}  # (slot, request nonce) -> incarnation
        self._claims: dict[str, tuple[int, float]] = {}  # join nonce -> (slot, claim expires at)
        # slots granted to a process whose liveliness token has not come yet -> until when that
        # grant keeps joiners off the slot (cleared when the slot's liveliness goes)
        self._granted_until: dict[int, float] = {}
        self._refused: set[tuple[int, str]] = set()  # (slot, nonce) asked for by id under a joiner's claim
        self._refused_new: list[tuple[int, str]] = []  # of those, the ones not yet taken (told)
        self.ready: list[tuple[int, str]] = []  # (slot, incarnation) granted since the last take

    def grant(self, rid: int, nonce: str, now: float = 0.0) -> str | None:
        """A process asks for slot `rid`'s goal at `now` (monotonic s): its incarnation (a new one
        for a new nonce), or None if a joiner with another nonce has claimed the slot (the asker,
        started with `--id`, is refused; `take_refused` gives each such asker once).
        The robot is ready once answered."""
        inc = self._granted.get((rid, nonce))
        if inc is None:
            joiner = next((n for n, (slot, _) in self._claims.items() if slot == rid), None)
            if joiner is not None and joiner != nonce:
                if (rid, nonce) not in self._refused:
                    self._refused.add((rid, nonce))
                    self._refused_new.append((rid, nonce))
                return None
            # a new process takes the slot: grant it the next incarnation
            count = self._grants.get(rid, 0)
            inc = f"{rid}.{count}"
            self._grants[rid] = count + 1
            self._granted[(rid, nonce)] = inc
            self.incarnation[rid] = inc
            self.ready.append((rid, inc))
            if not self.alive[rid]:  # its token is on the way: no joiner may claim the slot meanwhile
                self._granted_until[rid] = now + JOIN_CLAIM_S
        self.goal_delivered[rid] = True
        return inc

    def restore(self, holders: dict[int, str]) -> None:
        """A resumed world: the processes that held the slots when the crashed world died keep
        them (they still have their goals and carry their incarnations); each is ready once its
        liveliness token reaches this world, and the log is told again who holds what."""
        for rid, inc in sorted(holders.items()):
            if not 0 <= rid < self.n:
                continue
            self.incarnation[rid] = inc
            _, _, count = inc.partition(".")
            self._grants[rid] = max(self._grants.get(rid, 0), int(count) + 1 if count.isdigit() else 1)
            self.goal_delivered[rid] = True
            self.ready.append((rid, inc))

    @property
    def claims(self) -> dict[str, int]:
        """Pending and held join claims: nonce -> slot."""
        return {nonce: slot for nonce, (slot, _) in self._claims.items()}

    def take_refused(self) -> list[tuple[int, str]]:
        """(slot, nonce) of the processes refused a joiner's slot since the last call, each once."""
        refused, self._refused_new = self._refused_new, []
        return refused

    def take_ready(self) -> list[tuple[int, str]]:
        """The grants since the last call (the log says which process holds each slot)."""
        ready, self.ready = self.ready, []
        return ready

    def claim(self, nonce: str, now: float) -> SlotGrant | Refusal:
        """`zenform robot --join`: the lowest slot with no live process and no pending claim
        (a Refusal if there is none). Asking again with the same nonce gives the same slot."""
        if not 8 <= len(nonce) <= 64 or not nonce.isalnum():
            return Refusal("a join request needs a nonce of 8-64 letters or digits")
        for other, (slot, until) in list(self._claims.items()):
            if until < now and not self.alive[slot]:
                del self._claims[other]  # an expired claim, never followed by a robot
        mine = self._claims.get(nonce)
        if mine is not None:
            return SlotGrant(mine[0], self.n)
        claimed = {slot for slot, _ in self._claims.values()}
        claimed |= {slot for slot, until in self._granted_until.items() if until >= now}
        free = [i for i in range(self.n) if not self.alive[i] and i not in claimed]
        if not free:
            return Refusal(f"all {self.n} slots are taken")
        self._claims[nonce] = (free[0], now + JOIN_CLAIM_S)
        return SlotGrant(free[0], self.n)

    def set_alive(self, rid: int, alive: bool) -> bool:
        """A liveliness change; False if it changes nothing. A lost slot's goal counts as not
        delivered (a process back after a freeze answers first, see `resumed`) and its join
        claim is freed."""
        if bool(self.alive[rid]) == alive:
            return False
        self.alive[rid] = alive
        self._granted_until.pop(rid, None)  # its process showed up, or is gone: liveliness rules now
        if not alive:
            self.goal_delivered[rid] = False
            for nonce, (slot, _) in list(self._claims.items()):
                if slot == rid:  # a joined robot's slot is free again once its process is gone
                    del self._claims[nonce]
        return True

    def resumed(self, rid: int) -> bool:
        """A command from the holder of a slot whose goal was not (re)delivered: the process is
        back after a freeze or a partition and still has its goal. True the first time."""
        if self.goal_delivered[rid]:
            return False
        self.goal_delivered[rid] = True
        return True

    def ready_mask(self) -> np.ndarray:
        """Slots alive with their goal delivered: the robots a tick waits for."""
        return self.alive & self.goal_delivered
