"""What a run leaves behind: figures and PDF reports (:mod:`.figures`, :mod:`.cohort_report`;
this package is the only one importing matplotlib), the output folders of ``run``,
``robustness`` and ``cohort`` (:mod:`.run_outputs`, :mod:`.robustness_outputs`,
:mod:`.cohort_outputs`), and what ``run.json`` records (:mod:`.provenance`,
:mod:`.constraints`)."""
