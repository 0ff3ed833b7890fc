"""What a study is made of, as data: the session manifest (:mod:`.manifest`, read and written
by :mod:`.manifest_file`), ``init``'s guesses from file names (:mod:`.propose`), the protocol
(:mod:`.protocol`, read by :mod:`.protocol_file`) and its stress profiles
(:mod:`.profiles`), cohorts (:mod:`.cohort`, :mod:`.cohort_file`) and the checks of
``kinect-eval validate`` (:mod:`.validate`). Each configuration file's parser lives beside
the dataclass it builds."""
