"""The ranking behind the observation: pruned sorting networks and both ranking paths (network, K rounds)."""

from __future__ import annotations

import itertools

import pytest
import torch

from ldectl.sim import World
from ldectl.sim.observe import _MAX_NETWORK, sorting_network
from ldectl.specs import load_scenario
from ldectl.specs.formation import GridFormation
from ldectl.specs.scenario import ObservationSpec


@pytest.mark.parametrize("n", range(1, 13))
def test_sorting_network_sorts_the_first_k(n: int) -> None:
    # 0-1 principle: a comparator network sorts every input iff it sorts every 0/1 input
    for k in range(1, n + 1):
        pairs = sorting_network(n, k)
        for bits in itertools.product((0, 1), repeat=n):
            x = list(bits)
            for a, b in pairs:
                assert a < b
                if x[a] > x[b]:
                    x[a], x[b] = x[b], x[a]
            assert x[:k] == sorted(bits)[:k], (n, k, bits)


def _reference(w: World) -> dict[str, torch.Tensor]:
    pos, vel = w.positions, w.velocities
    spec = w.scenario
    r, kmax = spec.drone.sense_radius, spec.observation.max_neighbours
    ps, vs = spec.observation.position_scale, spec.observation.velocity_scale
    b, n, _ = pos.shape
    nb = torch.zeros(b, n, kmax, 6, dtype=pos.dtype)
    mask = torch.zeros(b, n, kmax, dtype=torch.bool)
    for e in range(b):
        d = torch.linalg.vector_norm(pos[e][None, :, :] - pos[e][:, None, :], dim=-1)  # [i, j]
        for i in range(n):
            cands = sorted((float(d[i, j]), j) for j in range(n) if j != i and float(d[i, j]) <= r)
            for s, (_, j) in enumerate(cands[:kmax]):
                nb[e, i, s] = torch.cat([(pos[e, j] - pos[e, i]) / ps, vel[e, j] / vs])
                mask[e, i, s] = True
    return {"neighbours": nb, "neighbour_mask": mask}


@pytest.mark.parametrize(("count", "max_neighbours"), [(5, 8), (12, 8), (30, 6), (2, 1)])
def test_neighbours_match_a_reference_on_both_paths(count: int, max_neighbours: int) -> None:
    spec = load_scenario("s3").model_copy(update={"observation": ObservationSpec(max_neighbours=max_neighbours)})
    w = World(spec, GridFormation(kind="grid", count=count), 3, dtype=torch.float64)
    ranker = w._measurer.near
    assert ranker is not None
    uses_network = len(sorting_network(count - 1, min(count - 1, max_neighbours))) <= _MAX_NETWORK
    assert (ranker.pairs is not None) == uses_network
    w.reset([0, 1, 2])
    gen = torch.Generator().manual_seed(3)
    for step in range(30):
        r = w.step(torch.randn(3, count, 3, generator=gen, dtype=torch.float64) * 6)
        if step % 10 == 9:
            ref = _reference(w)
            assert torch.equal(r.obs.neighbour_mask, ref["neighbour_mask"])
            assert torch.allclose(r.obs.neighbours, ref["neighbours"], atol=1e-9)
