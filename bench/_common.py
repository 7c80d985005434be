"""What the benchmarks share: networks with stable gains, free ports, a guarded main and what
the numbers were measured on."""

from __future__ import annotations

import argparse
import math
import os
import platform
import socket
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from typing import Any

import numpy as np

from cohesive.agent.gains import lemma1_beta_max
from cohesive.agent.process import interrupt_on_sigterm
from cohesive.protocols.scenario import Law, Scenario
from cohesive.twin.network import Network
from cohesive.twin.topologies import chain, grid

ALPHA = 0.1
"""α [1/s] of the benchmarks' DSR law."""


def parse_sizes(text: str, minimum: int = 1) -> tuple[int, ...]:
    """'4,100,1e4' → (4, 100, 10000); every size must be an integer ≥ ``minimum``."""
    try:
        sizes = tuple(int(float(part)) for part in text.split(",") if part.strip())
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < minimum:
        raise argparse.ArgumentTypeError(f"{text!r}: give robot counts ≥ {minimum}, e.g. 4,100")
    return sizes


def scenario_for(n: int, topology: str) -> tuple[Scenario, str]:
    """A chain of n robots, or the square grid nearest to n robots, and its shape's name."""
    if topology == "grid":
        side = max(2, round(math.sqrt(n)))
        return grid(side, side), f"grid {side}×{side}"
    return chain(n), "chain"


def stable_law(network: Network, dt: float) -> Law:
    """DSR with α = ALPHA and β = 1/bound: half Lemma 1's limit on the Gershgorin bound of λ_max,
    so long runs stay finite."""
    bound = float(np.max(abs(network.pinned_laplacian).sum(axis=1)))
    beta = 1.0 / bound
    if not beta < lemma1_beta_max(bound, ALPHA, dt):
        raise ValueError(f"beta = {beta:g} m/N is not stable on this network")
    return Law(kind="dsr", alpha=ALPHA, beta=beta)


def free_endpoint(protocol: str = "tcp") -> str:
    """A ``protocol``/127.0.0.1 endpoint (tcp, or tls for a secured fleet) on a TCP port
    nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"{protocol}/127.0.0.1:{probe.getsockname()[1]}"


def guarded_main(
    name: str,
    parser: argparse.ArgumentParser,
    run: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None,
) -> int:
    """Parse and run; an error, Ctrl-C or SIGTERM ends with a one-line message (every child
    process and Zenoh session is closed on the way out by ``run``'s own cleanup)."""
    args = parser.parse_args(argv)
    try:
        with interrupt_on_sigterm():
            return run(args)
    except KeyboardInterrupt:
        print(f"bench/{name}: interrupted", file=sys.stderr)
        return 130
    except (RuntimeError, ArithmeticError, ValueError) as exc:
        print(f"bench/{name}: error: {exc}", file=sys.stderr)
        return 1


def machine(**packages: str) -> dict[str, Any]:
    """What the numbers were measured on: Python, each name's distribution version
    (name=distribution), the CPU count and the architecture."""
    versions = {name: metadata.version(dist) for name, dist in packages.items()}
    return {
        "python": platform.python_version(),
        **versions,
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }
