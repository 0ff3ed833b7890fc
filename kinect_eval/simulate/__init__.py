"""Simulated sessions of a protocol, in the real file formats, with ground truth.

``simulate_session(out_dir, protocol="colombel2020", seed=0, tasks=None, repetitions=None,
duration_s=None, mocap_rate_hz=None, *, profile=None, true_offsets=False) -> SimulatedSession``
is the entry point and ``temporary_session(protocol, profile, seed, ...)`` the same in a
temporary folder, ``simulate_cohort(out_dir, n_subjects, ...)`` a cohort of them (see
:mod:`kinect_eval.simulate.api` and ``docs/simulation.md``). Modules: :mod:`.anthropometry`
(the subject), :mod:`.truth` (skeleton and motion), :mod:`.markers`, :mod:`.sensors` (the camera
error model fitted to the paper), :mod:`.literature` (a second one, from the published
characterisations of the trackers: ``error_model = "literature"``; :mod:`.literature_params`
parses its keys), :mod:`.protocol`, :mod:`.recordings` (in-memory simulation; the files are
written by :mod:`kinect_eval.simulate.writer`),
:mod:`.fit` (fitting the sensor models to the paper's raw columns), :mod:`.profiles` (stress
profiles: overrides of a protocol, ``protocols/stress/*.toml``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["SimulatedCohort", "SimulatedSession", "simulate_cohort", "simulate_session",
           "temporary_session"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from kinect_eval.simulate import api

        return getattr(api, name)
    raise AttributeError(name)
