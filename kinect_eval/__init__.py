"""kinect-eval: accuracy of depth-camera skeletons against motion capture, and their fusion.

Array convention (stated once, used everywhere)
-----------------------------------------------
* Time first: a trajectory of ``J`` points over ``N`` frames is an array of shape ``(N, J, 3)``.
* Positions are in **metres**, as float64; angles in radians; time in seconds.
* A missing sample is NaN (all three coordinates). Masks of shape ``(N, J)`` are boolean.
* Names carry units when they are not obvious: ``positions_m``, ``time_s``, ``rate_hz``.
* Joints are named by the canonical names of :mod:`kinect_eval.joints`; each sensor layout maps
  its SDK joints onto them.

Layers (each imports only the layers above it in this list; ``tests/test_layers.py`` fails
when an import, inside a function or not, breaks the order or closes a cycle)
-----------------------------------------------------------------------------------------
1. core, loose at the top: :mod:`.errors` (the :class:`~kinect_eval.errors.KinectEvalError`
   hierarchy), :mod:`.joints` (canonical names, layouts, segments), :mod:`.recordings` (the
   frozen recordings), :mod:`.segments` (segment lengths of a skeleton), :mod:`.results` (what
   a run returns);
2. :mod:`kinect_eval.io`: the file formats of recordings (C3D, TRC, Vicon CSV, Kinect 2 and
   Azure files, mappings, format detection, atomic writes, the package's data files); it
   imports nothing of the package but ``errors``, ``joints`` and ``recordings``;
3. :mod:`kinect_eval.reference`: reference joint centres from markers, marker sets, the body
   frame, gap filling, marker-set suggestion (the paper's §2.1);
4. :mod:`kinect_eval.alignment`: clocks, time alignment, camera calibration (§2.4);
5. :mod:`kinect_eval.fusion`: the human model and its kinematics, the EKF, the compiled
   kernels, the heuristics, swaps, adaptive R and the fusion driver (§2.2-2.3);
6. :mod:`kinect_eval.session`: a study as data: the session manifest, the protocol and its
   stress profiles, cohorts, validation (each file's parser beside the dataclass it builds);
7. :mod:`kinect_eval.evaluation`: errors, Tables 2-3, the comparison with the paper, cohort
   and robustness statistics (§3);
8. :mod:`kinect_eval.simulate`: the simulator of a protocol, and its writer;
9. :mod:`kinect_eval.report`: figures, PDF reports and the output folders (the only package
   importing matplotlib);
10. :mod:`kinect_eval.pipeline`: orchestration (a session run, one trial's stages, the
    robustness matrix, cohorts), over everything above; the CLI (``kinect_eval.cli``) is a
    thin layer over it.

Only :mod:`kinect_eval.fusion.kinematics` imports pinocchio. Files are read and written by
``io``, by the parsers of the project's own configuration files (in ``reference``,
``fusion.model``, ``session``, ``simulate.protocol``, ``evaluation.published``) and by the
writers of ``report`` and ``simulate.writer``: the array code of every stage reads none.
Errors a user can cause derive from :class:`kinect_eval.errors.KinectEvalError`.
"""

__version__ = "0.1.0"
