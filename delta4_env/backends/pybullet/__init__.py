"""The PyBullet backend: the closed-chain URDF (:mod:`.urdf`), the backend (:mod:`.backend`)
and its TinyRenderer frames (:mod:`.render`)."""
