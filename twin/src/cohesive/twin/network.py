"""The object model: springs between robots as a sparse Laplacian, and the leaders' virtual springs.

f = L y gives every robot's spring force [N] from displacements y [m] (paper Eq. 3); the pinned
Laplacian K = L + diag(k̂_d) (Eq. 5) has the spectrum that sets stability and settling time.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from cohesive.protocols.scenario import Scenario

DENSE_SPECTRUM_MAX_ROBOTS = 1000
"""Up to this many robots every eigenvalue is computed; beyond, only λ_min and λ_max."""

Array = npt.NDArray[np.float64]


def spring_laplacian(ids: Sequence[str], springs: Iterable[tuple[str, str, float]]) -> sp.csr_array:
    """L [N/m] over robots ``ids`` (in that order) for springs (a, b, k̂_ab): f = L y."""
    index = {robot_id: k for k, robot_id in enumerate(ids)}
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    for a_id, b_id, stiffness in springs:
        a, b = index[a_id], index[b_id]
        rows += [a, b, a, b]
        cols += [a, b, b, a]
        vals += [stiffness, stiffness, -stiffness, -stiffness]
    n = len(index)
    return sp.csr_array(sp.coo_array((vals, (rows, cols)), shape=(n, n)))


@dataclass(frozen=True)
class Spectrum:
    """Eigenvalues of the pinned Laplacian K [N/m]."""

    lambda_min: float
    lambda_max: float
    eigenvalues: Array | None
    """All eigenvalues in ascending order, or None for networks too large to list them."""

    def modes(self, samples: int = 2001) -> Array:
        """The eigenvalues, or for large networks a dense sample of [λ_min, λ_max].

        A maximum over the sample bounds the maximum over the true eigenvalues from above
        wherever the quantity is continuous in λ, so stability verdicts stay conservative.
        """
        if self.eigenvalues is not None:
            return self.eigenvalues
        return np.linspace(self.lambda_min, self.lambda_max, samples)


@dataclass(frozen=True)
class Network:
    """The robots of a scenario, in file order, and the object joining them."""

    ids: tuple[str, ...]
    laplacian: sp.csr_array
    """Spring Laplacian L [N/m]: L[k,k] = Σ_j k̂_kj, L[k,j] = −k̂_kj."""
    leader_stiffness: Array
    """k̂_{k,d} [N/m] per robot, 0 for followers; shape (n,)."""
    home: Array
    """Undeformed positions [m; world frame]; shape (n, 3)."""

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Network:
        """Build the object model of a validated scenario."""
        ids = tuple(scenario.robot_ids)
        springs = [(*spring.between, spring.stiffness) for spring in scenario.springs]
        laplacian = spring_laplacian(ids, springs)
        leader = np.array([robot.leader_stiffness or 0.0 for robot in scenario.robots])
        home = np.array([robot.home for robot in scenario.robots], dtype=np.float64)
        return cls(ids=ids, laplacian=laplacian, leader_stiffness=leader, home=home)

    @property
    def size(self) -> int:
        """Number of robots n."""
        return len(self.ids)

    @property
    def pinned_laplacian(self) -> sp.csr_array:
        """K = L + diag(k̂_d) [N/m] (paper Eq. 5)."""
        return sp.csr_array(self.laplacian + sp.diags_array(self.leader_stiffness))

    def forces(self, displacement: Array) -> Array:
        """Spring force on every robot [N] for displacements [m] of shape (n,) or (n, 3)."""
        return np.asarray(self.laplacian @ displacement)

    @cached_property
    def spectrum(self) -> Spectrum:
        """The pinned Laplacian's eigenvalues; exact extremes even for large networks."""
        pinned = self.pinned_laplacian
        if self.size <= DENSE_SPECTRUM_MAX_ROBOTS:
            values = np.linalg.eigvalsh(pinned.toarray())
            return Spectrum(float(values[0]), float(values[-1]), values)
        top = spla.eigsh(pinned, k=1, which="LA", return_eigenvectors=False)
        bottom = spla.eigsh(pinned.tocsc(), k=1, sigma=0.0, which="LM", return_eigenvectors=False)
        return Spectrum(float(bottom[0]), float(top[0]), None)
