"""Array layouts shared by every part of octoarm.

Node positions and velocities are arrays of shape ``(n_boundaries, 2, 2)``:
``[boundary i = 0..N, side (VENTRAL, DORSAL), component (X, Y)]`` in metres
(m/s for velocities).  Flattened in C order this is MODEL.md section 1's
state order ``[x(v_0), y(v_0), x(d_0), y(d_0), x(v_1), ...]``.

Muscle activations are a flat vector of ``3N + 1`` values in [0, 1]:

* ``[0, N)``          ventral longitudinal muscle of segment k, nodes (v_k, v_k+1)
* ``[N, 2N)``         dorsal longitudinal muscle of segment k, nodes (d_k, d_k+1)
* ``[2N, 3N + 1)``    transverse muscle of boundary i, nodes (v_i, d_i)
"""

VENTRAL = 0
DORSAL = 1
X = 0
Y = 1


def n_muscles(n_segments: int) -> int:
    """Number of muscles (3N + 1) of an arm of ``n_segments`` segments."""
    return 3 * n_segments + 1


def ventral_slice(n_segments: int) -> slice:
    """Slice of the activation vector holding the ventral longitudinal muscles."""
    return slice(0, n_segments)


def dorsal_slice(n_segments: int) -> slice:
    """Slice of the activation vector holding the dorsal longitudinal muscles."""
    return slice(n_segments, 2 * n_segments)


def transverse_slice(n_segments: int) -> slice:
    """Slice of the activation vector holding the transverse muscles (one per boundary)."""
    return slice(2 * n_segments, 3 * n_segments + 1)
