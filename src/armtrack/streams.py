"""The one seed rule: every component of every episode gets its own random stream.

A run has a seed ``s`` and B episodes.  **Episode b's seed is ``s + b``** (or
the b-th entry when a list of per-episode seeds is given), so the single run
with seed ``s + b`` is episode b of the batch, draw for draw.  Every
component of an episode then draws from its own stream, derived from that
episode's seed alone::

    SeedSequence(episode_seed, spawn_key=(run, STREAMS[name]))

==============  ===========================================================
stream name     what draws from it
==============  ===========================================================
``noise``       disturbances of the plant (torque noise)
``controller``  the controller family's ``init`` (B = 1: its own stream)
``sensor``      joint-sensor noise (``simulate(sensor_noise=...)``)
``estimator``   the estimator hook of ``simulate``
``target``      a random target's motion (random walk, manoeuvres)
``camera``      the stereo camera: pixel noise, drops, outliers, occlusions
``tracker``     the vision tracker's filter (particle-filter draws)
==============  ===========================================================

``run`` separates independent repetitions with the same episode seeds (an
ILC trial, a held-out model-selection run): with the same seeds and run,
every estimator sees the same camera noise (common random numbers).

Two runs whose seed ranges overlap share those episodes: seed 0 with 20
episodes and seed 10 with 20 episodes have episodes 10..19 in common.  This
is deliberate (it is what makes a batch equal its single runs); use seeds
20 apart for independent batches.
"""

from __future__ import annotations

import numpy as np

from armtrack.errors import InputError

__all__ = ["STREAMS", "episode_seeds", "stream", "episode_streams"]

#: Stream names and their fixed indices (never renumber: results depend on them).
STREAMS = {"noise": 0, "controller": 1, "sensor": 2, "estimator": 3, "target": 4, "camera": 5,
           "tracker": 6}


def episode_seeds(seed, B: int) -> list[np.random.SeedSequence]:
    """The B episodes' seed sequences.

    Parameters
    ----------
    seed : int, SeedSequence or sequence of B ints / SeedSequences
        An int ``s`` gives episodes ``s, s + 1, ..., s + B - 1``; a
        SeedSequence is episode 0 and its spawned children the others
        (``spawn_key + (b,)``, for b >= 1); a sequence gives each episode
        its own.
    B : int
        Number of episodes.

    Returns
    -------
    list of B SeedSequence
    """
    if seed is None:
        raise InputError("a seed is required (randomness is passed in, never global)", path="seed")
    if isinstance(seed, bool):
        raise InputError("expected an integer seed, got a boolean", path="seed")
    if isinstance(seed, (int, np.integer)):
        if seed < 0:
            raise InputError(f"expected a seed >= 0, got {seed}", path="seed")
        return [np.random.SeedSequence(int(seed) + b) for b in range(B)]
    if isinstance(seed, np.random.SeedSequence):
        return [seed] + [np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key + (b,))
                         for b in range(1, B)]
    seeds = list(seed)
    if len(seeds) != B:
        raise InputError(f"expected {B} per-episode seeds, got {len(seeds)}", path="seed")
    out = []
    for s in seeds:
        if isinstance(s, np.random.SeedSequence):
            out.append(s)
        elif isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0:
            out.append(np.random.SeedSequence(int(s)))
        else:
            raise InputError(f"expected per-episode seeds that are integers >= 0, got {s!r}", path="seed")
    return out


def stream(episode: np.random.SeedSequence, name: str, run: int = 0) -> np.random.SeedSequence:
    """The seed sequence of component ``name`` of one episode (see the module table)."""
    try:
        k = STREAMS[name]
    except KeyError:
        raise InputError(f"unknown stream {name!r}; valid: {', '.join(STREAMS)}", path="stream") from None
    return np.random.SeedSequence(episode.entropy, spawn_key=tuple(episode.spawn_key) + (int(run), k))


def episode_streams(seed, B: int, names, run: int = 0) -> dict[str, list[np.random.Generator]]:
    """One Generator per episode for each component in ``names``: ``{name: [B Generators]}``.

    Examples
    --------
    >>> g = episode_streams(3, 2, ["camera", "tracker"])
    >>> h = episode_streams(4, 1, ["camera"])          # episode 1 of the batch, alone
    >>> bool(g["camera"][1].random() == h["camera"][0].random())
    True
    """
    eps = episode_seeds(seed, B)
    return {nm: [np.random.default_rng(stream(e, nm, run)) for e in eps] for nm in names}
