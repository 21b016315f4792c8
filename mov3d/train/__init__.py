"""Stage 3-4 training: ``pretrain`` (GeoLink on shards) and, later, ``finetune`` (the policy)."""
