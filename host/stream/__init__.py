"""Real-time runs: the firmware closes the loop on its own control timer; the host streams the
reference ahead of use and logs the telemetry (``hemsmc stream``).

* :mod:`.session` — the messages of a run over a link: START, reference frames under flow
  control, telemetry rows, STATUS keep-alives, STOP and the target's report.
* :mod:`.run` — one run into a directory: log.csv and telemetry.csv as rows arrive, metrics.json,
  figures; Ctrl-C and SIGTERM stop the target first.
"""
