"""Region graph of :class:`models.mfd.MFDRegionPlant`: adjacency, routes, lights, free-flow times.

Trips to non-adjacent regions travel along a shortest path of adjacent
regions; these helpers build the adjacency from the lights (or given
neighbour pairs), the next region on a shortest path, the matrices that
average the lights of each boundary and of each region's interior, and the
free-flow trip time along a path.
"""
from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np

from .mfd_config import Light

__all__ = ["region_adjacency", "shortest_next_hop", "light_incidence", "free_flow_trip_time"]


def region_adjacency(names: Sequence[str], lights: Sequence[Light],
                     neighbours: Sequence[tuple] | None = None) -> np.ndarray:
    """Adjacency of the regions (undirected, no self-loops).

    Parameters
    ----------
    names : sequence of str
        Region names, in region order.
    lights : sequence of Light
        The controlled lights; each boundary light links its two regions.
    neighbours : sequence of (str, str), optional
        Pairs of adjacent regions; replaces the pairs given by the lights
        (which must then be among them). Default: every pair linked by a
        boundary light, or all pairs if there are none.

    Returns
    -------
    numpy.ndarray
        Boolean ``(p, p)`` matrix, symmetric, with a false diagonal.

    Raises
    ------
    ValueError
        On a light or neighbour pair naming an unknown region, a boundary
        light from a region to itself, a bad neighbour pair, or a boundary
        light between regions that are not neighbours.
    """
    idx = {nm: i for i, nm in enumerate(names)}
    p = len(names)
    adj = np.zeros((p, p), dtype=bool)
    for lt in lights:
        if lt.region not in idx or (lt.to_region is not None and lt.to_region not in idx):
            raise ValueError(f"light {lt.name}: unknown region")
        if lt.to_region is not None:
            a, b = idx[lt.region], idx[lt.to_region]
            if a == b:
                raise ValueError(f"light {lt.name}: boundary from a region to itself")
            adj[a, b] = adj[b, a] = True
    if neighbours is not None:
        adj[:] = False
        for a, b in neighbours:
            if a not in idx or b not in idx or a == b:
                raise ValueError(f"bad neighbour pair {(a, b)}")
            adj[idx[a], idx[b]] = adj[idx[b], idx[a]] = True
        for lt in lights:
            if lt.to_region is not None and not adj[idx[lt.region], idx[lt.to_region]]:
                raise ValueError(f"light {lt.name} on a boundary of non-neighbours")
    elif not adj.any():
        adj[:] = True
    np.fill_diagonal(adj, False)
    return adj


def shortest_next_hop(adj: np.ndarray) -> np.ndarray:
    """Next region on a shortest path between every pair of regions.

    Parameters
    ----------
    adj : numpy.ndarray
        Boolean ``(p, p)`` adjacency (undirected).

    Returns
    -------
    numpy.ndarray
        Integer ``(p, p)`` matrix: ``nh[i, j]`` is the region after ``i`` on
        a shortest path from ``i`` to ``j`` (``nh[i, i] = i``).

    Raises
    ------
    ValueError
        If the region graph is not connected.
    """
    p = adj.shape[0]
    nh = np.tile(np.arange(p), (p, 1))  # nh[i, i] = i
    for j in range(p):  # BFS from destination j over the undirected graph
        dist = np.full(p, -1)
        dist[j] = 0
        q = deque([j])
        while q:
            k = q.popleft()
            for m in np.nonzero(adj[k])[0]:
                if dist[m] < 0:
                    dist[m] = dist[k] + 1
                    nh[m, j] = k
                    q.append(m)
        if np.any(dist < 0):
            raise ValueError("the region graph is not connected")
    return nh


def light_incidence(names: Sequence[str], lights: Sequence[Light]) -> tuple:
    """Averaging matrices from the lights to the boundaries and regions they sit on.

    Parameters
    ----------
    names : sequence of str
        Region names, in region order.
    lights : sequence of Light
        The controlled lights, in input order (regions already checked, as
        :func:`region_adjacency` does).

    Returns
    -------
    pairs : list of (int, int)
        The boundaries ``(from, to)`` with at least one light, sorted.
    boundary : numpy.ndarray
        ``(len(pairs), n_lights)``: row ``b`` averages the lights on boundary
        ``pairs[b]``.
    internal : numpy.ndarray
        ``(p, n_lights)``: row ``i`` averages the lights internal to region
        ``i`` (a zero row if it has none).
    """
    idx = {nm: i for i, nm in enumerate(names)}
    p, m = len(names), len(lights)
    pairs = sorted({(idx[lt.region], idx[lt.to_region]) for lt in lights
                    if lt.to_region is not None})
    Bm = np.zeros((len(pairs), m))
    for l, lt in enumerate(lights):
        if lt.to_region is not None:
            Bm[pairs.index((idx[lt.region], idx[lt.to_region])), l] = 1.0
    Bm /= np.maximum(Bm.sum(1, keepdims=True), 1.0)
    Im = np.zeros((p, m))
    for l, lt in enumerate(lights):
        if lt.to_region is None:
            Im[idx[lt.region], l] = 1.0
    Im /= np.maximum(Im.sum(1, keepdims=True), 1.0)
    return pairs, Bm, Im


def free_flow_trip_time(next_hop: np.ndarray, trip_length: np.ndarray,
                        v_free: np.ndarray) -> np.ndarray:
    """Free-flow trip time (h) of every origin-destination pair along its path.

    Parameters
    ----------
    next_hop : numpy.ndarray
        ``(p, p)`` next regions, from :func:`shortest_next_hop`.
    trip_length : numpy.ndarray
        Average trip length in each region (km), ``(p,)``.
    v_free : numpy.ndarray
        Free-flow speed of each region (km/h), ``(p,)``.

    Returns
    -------
    numpy.ndarray
        ``(p, p)``: the sum of ``trip_length / v_free`` over the regions of
        the path from the origin (row) to the destination (column), both
        included.
    """
    p = next_hop.shape[0]
    tff = np.zeros((p, p))
    for i in range(p):
        for j in range(p):
            k, t = i, trip_length[i] / v_free[i]
            while k != j:
                k = next_hop[k, j]
                t += trip_length[k] / v_free[k]
            tff[i, j] = t
    return tff
