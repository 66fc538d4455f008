"""harness: the orchestration of the simulation harness, the top floor (docs/architecture.md).

Scenario files into typed settings (:mod:`harness.scenario`), recording one drive
(:mod:`harness.recording`, with its camera stage and the drive's tables), the study behind
``rvd run`` (:mod:`harness.study`) and its report (:mod:`harness.report`), and the harness's
commands (:mod:`harness.commands`: ``rvd scenarios``, ``traffic``, ``simulate``, ``run``), which the
``rvd`` command finds through the ``rvd.commands`` entry points. It may import ``rvd``, ``sim`` and
``sensors``; nothing imports it.
"""
