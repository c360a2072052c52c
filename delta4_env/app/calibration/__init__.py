"""``delta4 calibrate``: the rig model's parameters fitted to the paper's rows
(docs/rig-model.md): the fitted and held-out rows (:mod:`.targets`), the search space and
objective (:mod:`.objective`), the study on Ray Tune (:mod:`.study`), its report
(:mod:`.report`), and the one-source-at-a-time diagnostic (:mod:`.sources`)."""
