"""`zenform record`'s options, apart from the recorder: every verb builds the CLI's parser, and
none but `zenform record` should import the recorder for it.

`--topics` and `--exclude` (and `zenform replay --topics`) take Zenoh key expressions, matched
as Zenoh matches them (`zenoh.KeyExpr.includes`): `*` is one chunk between slashes, `**` any
number of chunks, `$*` part of a chunk. So `zenform/*/robot/*/cmd` is every robot's commands and
`**/world/state` the world's states in any swarm. A pattern that is not a key expression is
refused in one line (exit 2).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from ..args import duration, size

MIN_SPLIT_SIZE = 1000  # bytes: a smaller split limit would give a file per message


def key_expression(text: str) -> str:
    """Argparse type: a Zenoh key expression (checked by `zenoh.KeyExpr`, imported only when one is given)."""
    import zenoh

    try:
        zenoh.KeyExpr(text)
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError; its text names the rule broken
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        reason = reason.split(" at /")[0]  # the Rust source location helps no user
        raise argparse.ArgumentTypeError(f"{text!r} is not a Zenoh key expression ({reason}); "
                                         "e.g. zenform/*/robot/*/cmd or **/world/state") from None
    return text


class TopicFilter:
    """Which topics pass: those some `topics` expression includes (all, if none given) and no
    `exclude` expression includes (Zenoh's key-expression semantics). A topic that is not a Zenoh
    key (a viewing channel such as `/foxglove/scene`) never passes. Answers are cached per topic."""

    CACHE = 65_536  # distinct topics remembered (a flood on random keys must not grow it unbounded)

    def __init__(self, topics: Sequence[str] | None = None, exclude: Sequence[str] | None = None) -> None:
        import zenoh

        self._zenoh = zenoh
        self.include = [zenoh.KeyExpr(t) for t in topics or ()]
        self.exclude = [zenoh.KeyExpr(t) for t in exclude or ()]
        self._seen: dict[str, bool] = {}

    def __call__(self, topic: str) -> bool:
        """Does `topic` pass?"""
        hit = self._seen.get(topic)
        if hit is None:
            hit = self._decide(topic)
            if len(self._seen) >= self.CACHE:
                self._seen.clear()
            self._seen[topic] = hit
        return hit

    def _decide(self, topic: str) -> bool:
        try:
            key = self._zenoh.KeyExpr(topic)
        except Exception:  # noqa: BLE001 - not a Zenoh key
            return False
        if self.include and not any(k.includes(key) for k in self.include):
            return False
        return not any(k.includes(key) for k in self.exclude)


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """`--split-size` and `--split-duration` for `zenform record` (values land in args.split_size,
    args.split_duration; `zenform.roles.recorder.config_from` reads them), `--topics`/`--exclude`,
    `--skip-sensing` and `--scene`."""
    parser.add_argument("--topics", nargs="+", type=key_expression, metavar="KEYEXPR",
                        help="record only the keys these Zenoh key expressions include "
                             "(e.g. 'zenform/*/world/**' '**/cmd'; default: every key of the swarm)")
    parser.add_argument("--exclude", nargs="+", type=key_expression, metavar="KEYEXPR",
                        help="do not record the keys these Zenoh key expressions include (e.g. '**/sense')")
    parser.add_argument("--skip-sensing", action="store_true",
                        help="do not record the robots' sensing (with sensing relays, it would cross to this "
                             "host only for the recorder; resim and info need only states and commands)")
    parser.add_argument("--scene", choices=("auto", "protobuf", "json", "none"), default="auto",
                        help="Foxglove's channels: protobuf (the SDK's SceneUpdate, with the plot and event "
                             "channels of `zenform foxglove`; needs zenform[foxglove]), json (the scene alone, "
                             "no SDK needed), none; auto: protobuf if the SDK is installed (default)")
    g = parser.add_argument_group("splitting (files <stem>_0.mcap, <stem>_1.mcap, ...)")
    g.add_argument("--split-size", type=size(MIN_SPLIT_SIZE), metavar="BYTES",
                   help="start the next file once this one passes BYTES (e.g. 50MB, 200kB, 1GiB)")
    g.add_argument("--split-duration", type=duration(0, strict=True), metavar="S",
                   help="start the next file once its first message is older than S (e.g. 30s, 500ms, 5min)")
