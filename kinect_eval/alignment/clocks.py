"""Which clock offset each camera of a trial gets, and why (docs/calibration.md).

Pure: the session's specs and recordings in memory in, decisions out. For every sensor of a
trial, in this order:

1. ``manifest``: the trial's ``time_offsets_s`` states it;
2. ``manifest (group)``: another sensor of its sync group has a stated offset in this trial
   (one clock, one offset: the mean of the stated ones);
3. ``mocap_sync``: its sync group is declared hardware-synchronised with the mocap
   (``[[sync_groups]] mocap_sync = true``, offset ``offset_s``, default 0);
4. ``estimated``: one joint estimate per clock (:func:`kinect_eval.alignment.timealign.
   estimate_joint_offset`): every camera of a sync group against the mocap at once (their
   shared offset), and, when the trial belongs to a ``recording_run``, the same clock in every
   trial of that run (the estimate is then computed over the run by the caller and passed in
   ``run_estimates``).

An estimate that is not trustworthy (the trust rule of ``timealign``) is handled by
``on_untrusted``: ``"use"`` (default) uses it all the same when it was found, the raw clocks
(offset 0) when not, and says so in the run summary; ``"stop"`` raises
:class:`~kinect_eval.errors.CalibrationError` naming the trial and sensors and asking for
``time_offsets_s``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinect_eval.alignment.timealign import OffsetEstimate, alignment_pair, estimate_joint_offset
from kinect_eval.errors import CalibrationError
from kinect_eval.recordings import JointCentres, SkeletonRecording

__all__ = ["ClockOffset", "ON_UNTRUSTED", "clocks_of", "clocks_to_estimate", "estimate_clock",
    "resolve_trial_offsets"]

#: What a run may do with an untrustworthy estimate.
ON_UNTRUSTED: tuple[str, ...] = ("use", "stop")


@dataclass(frozen=True)
class ClockOffset:
    """The offset a sensor gets in one trial (camera clock minus mocap clock, s).

    ``source``: ``manifest``, ``manifest (group)``, ``mocap_sync``, ``estimated`` or
    ``not found``; ``clock``: ``group:<id>`` or ``sensor:<id>``; ``pooled``: what the
    estimate pooled (``camera``, ``group of N``, ``run of N trials``); ``ci_s``: its
    confidence interval; ``trusted``: stated offsets are trusted; ``action``: what the run did
    with it (``used``, ``used although untrusted``, ``raw clocks (not found)``); ``members``:
    for a group, each camera's own estimate (s; NaN when not found), a consistency check.
    """

    sensor_id: str
    offset_s: float
    source: str
    clock: str
    trusted: bool
    quality: float = float("nan")
    ci_s: tuple[float, float] = (float("nan"), float("nan"))
    pooled: str = ""
    reason: str = ""
    action: str = "used"
    members: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"offset_s": self.offset_s, "source": self.source, "clock": self.clock,
                "trusted": self.trusted, "quality": self.quality, "ci_s": list(self.ci_s),
                "pooled": self.pooled, "reason": self.reason, "action": self.action,
                "members": dict(self.members)}


def clocks_of(session: Any) -> dict[str, list[str]]:
    """Clock -> its sensors (manifest order)."""
    out: dict[str, list[str]] = {}
    for s in session.sensors:
        out.setdefault(session.clock_of(s.id), []).append(s.id)
    return out


def clocks_to_estimate(session: Any, trial: Any) -> dict[str, list[str]]:
    """The clocks of ``trial`` whose offset is neither stated nor hardware-synchronised."""
    out = {}
    for clock, sids in clocks_of(session).items():
        if any(s in trial.time_offsets_s for s in sids):
            continue
        if session.known_group_offset(sids[0]) is not None:
            continue
        out[clock] = sids
    return out


def estimate_clock(
    pairs: Sequence[Any], *, max_offset_s: float, **kw: Any
) -> OffsetEstimate:
    """The joint estimate of one clock from its alignment pairs (cameras x trials)."""
    return estimate_joint_offset(list(pairs), max_lag_s=max_offset_s, **kw)


def resolve_trial_offsets(
    session: Any,
    trial: Any,
    reference: JointCentres,
    recordings: Mapping[str, SkeletonRecording],
    *,
    max_offset_s: float,
    run_estimates: Mapping[str, OffsetEstimate] | None = None,
    on_untrusted: str = "use",
    estimate_kw: Mapping[str, Any] | None = None,
) -> dict[str, ClockOffset]:
    """Every sensor's :class:`ClockOffset` in ``trial`` (rules in the module docstring)."""
    if on_untrusted not in ON_UNTRUSTED:
        raise CalibrationError(f"on_untrusted must be one of {', '.join(ON_UNTRUSTED)}, not "
                               f"{on_untrusted!r}")
    kw = dict(estimate_kw or {})
    out: dict[str, ClockOffset] = {}
    bad: list[str] = []
    run_estimates = run_estimates or {}
    for clock, sids in clocks_of(session).items():
        stated = [float(trial.time_offsets_s[s]) for s in sids if s in trial.time_offsets_s]
        known = session.known_group_offset(sids[0])
        if stated or known is not None:
            for s in sids:
                if s in trial.time_offsets_s:
                    out[s] = ClockOffset(s, float(trial.time_offsets_s[s]), "manifest", clock,
                                         True)
                elif stated:
                    out[s] = ClockOffset(s, float(np.mean(stated)), "manifest (group)", clock,
                                         True)
                else:
                    assert known is not None
                    out[s] = ClockOffset(s, known, "mocap_sync", clock, True)
            continue
        pairs = {s: alignment_pair(reference, recordings[s]) for s in sids}
        if clock in run_estimates:
            est = run_estimates[clock]
            pooled = f"run {trial.recording_run} ({est.n_pairs} recordings)"
        else:
            est = estimate_clock(list(pairs.values()), max_offset_s=max_offset_s, **kw)
            pooled = "camera" if len(sids) == 1 else f"group of {len(sids)}"
        members: dict[str, float] = {}
        if len(sids) > 1:  # each camera alone: the group's consistency, for the summary
            for s in sids:
                e = estimate_clock([pairs[s]], max_offset_s=max_offset_s, **kw)
                members[s] = e.offset_s
        if est.found:
            off, source = float(est.offset_s), "estimated"
            action = "used" if est.trustworthy else "used although untrusted"
        else:
            off, source, action = 0.0, "not found", "raw clocks (not found)"
        if not est.trustworthy:
            bad.append(f"{', '.join(sids)}: {est.reason}")
        for s in sids:
            out[s] = ClockOffset(
                s, off, source, clock, bool(est.trustworthy), float(est.quality),
                (float(est.ci_low_s), float(est.ci_high_s)), pooled, est.reason, action,
                members)
    if bad and on_untrusted == "stop":
        raise CalibrationError(
            f"trial {trial.id}: clock offset not trustworthy for " + "; ".join(bad)
            + ". Give it in the manifest (trials.time_offsets_s, or a sync group with "
            "mocap_sync), or run with untrusted offsets used ([alignment] on_untrusted = "
            "\"use\")")
    return {s.id: out[s.id] for s in session.sensors}
