"""`zenform secure init DIR`: the CA, certificates, passwords and access rules of secure mode."""

from __future__ import annotations

import argparse

from .args import integer, output_dir


def cmd_secure_init(args: argparse.Namespace) -> int:
    """`zenform secure init DIR`: write the secure-mode files and print what was made in one line."""
    from protocol.secure import init_secure_dir

    hosts = [h for h in args.hosts.split(",") if h.strip()]
    d = init_secure_dir(args.dir, robots=args.robots, hosts=hosts, swarm=args.swarm, force=args.force)
    print(f"secure mode for swarm {args.swarm!r} in {d}: CA, router (valid for {', '.join(hosts)}), world, "
          f"recorder, operator, relay and robot-0..robot-{args.robots - 1}; "
          f"use --secure {d} on every role and tls/ endpoints")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Adds `zenform secure init DIR --robots N` to the `zenform` verbs."""
    p = subparsers.add_parser("secure", help="secure mode: make the certificates, passwords and access rules")
    sub = p.add_subparsers(dest="secure_verb", metavar="ACTION", parser_class=type(p))
    sub.required = True
    i = sub.add_parser("init", help="create a CA and one certificate + password per role and robot slot")
    i.add_argument("dir", type=output_dir, help="directory to create (refused if it exists and is not empty, unless --force)")
    i.add_argument("--robots", type=integer(1), required=True, metavar="N", help="robot slots 0..N-1")
    i.add_argument("--hosts", default="127.0.0.1,localhost", metavar="H,H",
                   help="names and addresses clients and routers dial a router at (the router certificate's "
                        "SANs; default 127.0.0.1,localhost)")
    i.add_argument("--swarm", default="default", help="the swarm the access rules are for (default: default)")
    i.add_argument("--force", action="store_true", help="replace the keys and certificates of an existing DIR")
    i.set_defaults(func=cmd_secure_init)
    return p
