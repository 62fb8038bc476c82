"""How depth is scored: the standard metrics (``metrics``), the region, cue and uncertainty scoring of a replay or
an evaluation (``scoring``), the video metrics over ego-motion (``video_metrics``), ``evaluate`` over a dataset,
the speed benchmark (``benchmark``), and what people look at (``plots``, ``preview``)."""
