"""The thermal task's bookkeeping around the per-slice step in two passes (kilnd.algorithms.jit:
compiled with the slice kernels, when the task runs compiled), where the numpy code of
kilnd.tasks.thermal makes ~30 whole-array passes. At 10 000 slices (40 000 inputs) those passes
cost about as much as the observers themselves.

Each gives what its numpy counterpart gives (integers and maxima: exactly; a NaN in a maximum
wins, as in np.max):

- ``image_scan``: over the image, which inputs are bad and which usable (not bad, finite) for
  the sensor alarms and the estimator, the hottest good finite thermocouple (ThermalTask._hottest)
  and the hottest good shell reading (ThermalTask._measured_alarms); the observers' held inputs
  where good, and each slice's worst input quality (ThermalTask._step_all_good).
- ``slice_qualities``: ThermalTask._quality's two quality arrays from the inputs' quality and
  when each slice settles, then the maxima over the slices that _hottest and the BZT alarm take.
"""

from __future__ import annotations

import math

from kilnd.algorithms.jit import kernel
from kilnd.signals.quality import Quality

_GOOD, _UNCERTAIN, _BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
_NEG_INF = -math.inf


@kernel
def image_scan(value, quality, tc_mask, shell_mask, node_of, slice_of, t, bad, usable, held, last_good, q_obs):
    """bad[k] (quality BAD) and usable[k] (not bad and finite), filled. An observer input k (node
    node_of[k] >= 0 of slice slice_of[k]) not bad: held[node, slice] := its value, last_good := t
    (ThermalTask's rule for its held inputs), and q_obs (N,) the worst quality of a slice's good
    observer inputs (GOOD if none). Returns (the hottest good finite thermocouple, -inf if none;
    the hottest good shell reading, NaN if one is NaN, -inf if none; whether any shell reading is
    good; whether any observer input is bad; whether any input is bad)."""
    hot = _NEG_INF
    shell = _NEG_INF
    any_shell = False
    obs_bad = False
    any_bad = False
    for i in range(q_obs.shape[0]):
        q_obs[i] = _GOOD
    for k in range(value.shape[0]):
        v = value[k]
        q = quality[k]
        b = q == _BAD
        finite = math.isfinite(v)
        bad[k] = b
        usable[k] = finite and not b
        j = node_of[k]
        if b:
            any_bad = True
            if j >= 0:
                obs_bad = True
            continue
        if j >= 0:
            i = slice_of[k]
            held[j, i] = v
            last_good[j, i] = t
            if q > q_obs[i]:
                q_obs[i] = q
        if tc_mask[k] and finite and v > hot:
            hot = v
        if shell_mask[k]:
            any_shell = True
            if shell == shell and (v != v or v > shell):
                shell = v
    return hot, shell, any_shell, obs_bad, any_bad


@kernel
def slice_qualities(t, q_in, good_from_t1, good_from_q, conv_t1, conv_q, use_conv, running, t1_hat, out_t1, out_q):
    """out_t1, out_q: each slice's T1 hat and q hat quality (its inputs' q_in; UNCERTAIN until
    t reaches its good_from and, with use_conv, its estimate has converged; BAD where it does not
    run). Returns (whether a running slice's T1 hat is BAD; the hottest finite T1 hat not BAD,
    -inf if none; the maximum T1 hat not BAD, NaN if one is NaN, -inf if none; whether any T1 hat
    is not BAD)."""
    any_bad = False
    hot = _NEG_INF
    bzt = _NEG_INF
    usable = False
    for i in range(q_in.shape[0]):
        q = q_in[i]
        s1 = t >= good_from_t1[i]
        s2 = t >= good_from_q[i]
        if use_conv:
            s1 = s1 and conv_t1[i]
            s2 = s2 and conv_q[i]
        g1 = _GOOD if s1 else _UNCERTAIN
        g2 = _GOOD if s2 else _UNCERTAIN
        q1 = q if q > g1 else g1
        q2 = q if q > g2 else g2
        if not running[i]:
            q1 = q2 = _BAD
        out_t1[i] = q1
        out_q[i] = q2
        if q1 == _BAD:
            if running[i]:
                any_bad = True
            continue
        v = t1_hat[i]
        usable = True
        if math.isfinite(v) and v > hot:
            hot = v
        if bzt == bzt and (v != v or v > bzt):
            bzt = v
    return any_bad, hot, bzt, usable
