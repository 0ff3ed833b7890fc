"""The ``kinect-eval`` command line: thin wrappers over :mod:`kinect_eval.pipeline.run` and
friends."""
