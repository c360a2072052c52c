"""Studies on Ray Tune: one engine (:mod:`.engine`) under robustness (:mod:`.robustness`), gain
tuning (:mod:`.tune`) and multi-seed training (:mod:`.multiseed`); docs/studies.md."""
