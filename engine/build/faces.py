"""The face DOF of a space spec: which stable poses it keeps, with which prior.

Shared by the checks (which know the mesh's stable-pose probabilities from the facts cache)
and the builder (which holds the mesh); no numpy, so `actsense validate` stays light.
"""

from __future__ import annotations


def face_choice(face, probabilities: list[float]) -> tuple[list[int], list[float]]:
    """(numbers, prior) a space's ``face`` field keeps, over a mesh whose stable poses have
    ``probabilities`` (most probable first; pose n is the n-th).

    ``any``: every pose with trimesh's probabilities; a list: those numbers with trimesh's
    probabilities renormalised (uniform when they are all 0); a mapping: the user's weights,
    normalised. Raises ValueError with the message a check reports.
    """
    k = len(probabilities)
    if face == "any":
        if k < 2:
            raise ValueError(
                f"the part has {k} stable pose: there is no face to choose; leave `face` out "
                "(and set the part down with `object.rest: stable`)"
            )
        numbers = list(range(1, k + 1))
        weights = [float(p) for p in probabilities]
    else:
        if isinstance(face, dict):
            numbers = [int(n) for n in face]
            weights = [float(w) for w in face.values()]
        else:
            numbers = [int(n) for n in face]
            weights = None
        if not numbers:
            raise ValueError("face: no stable pose is kept; give at least one number, or `any`")
        if len(set(numbers)) != len(numbers):
            raise ValueError(f"face: a number appears twice in {numbers}")
        bad = [n for n in numbers if n < 1 or n > k]
        if bad:
            raise ValueError(
                f"face {bad[0]} is out of range: the part has {k} stable pose{'s' if k != 1 else ''} (numbers 1 to {k})"
            )
        if weights is None:
            weights = [float(probabilities[n - 1]) for n in numbers]
            if not sum(weights) > 0:
                weights = [1.0] * len(numbers)
        order = sorted(range(len(numbers)), key=numbers.__getitem__)
        numbers = [numbers[i] for i in order]
        weights = [weights[i] for i in order]
    total = sum(weights)
    if not total > 0:
        raise ValueError("face: the weights sum to 0; give at least one face a positive weight")
    return numbers, [w / total for w in weights]


def weights_note(face) -> str | None:
    """A warning for user weights that do not sum to 1 (they are normalised), else None."""
    if isinstance(face, dict) and face:
        total = sum(float(w) for w in face.values())
        if total > 0 and abs(total - 1.0) > 0.01:
            return f"face: the weights sum to {total:g}, not 1; they are taken as relative and normalised"
    return None
