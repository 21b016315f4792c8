"""mov3d: build 3D multiview pretraining datasets (3D-MOV) and train HyperMVP-style models on them.

Stages (imports point one way: cli -> train -> models/policy/sim -> render -> ingest/store):

- ``mov3d.ingest``  real 3D sources -> a store of coloured point clouds + Parquet manifests
- ``mov3d.store``   the cloud files, the manifests, atomic writes, the ingest state
- ``mov3d.executor`` the worker-pool interface every stage runs its per-item work through
"""

__version__ = "0.1.0"

#: Version of the on-disk contract (cloud files, manifests, shard JSON). Bump on any incompatible change.
SCHEMA_VERSION = 1
