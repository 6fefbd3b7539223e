"""The render farm: runs a shot's per-step jobs (`pipeline simulate`, `pipeline texture --step N`,
`render frame --step N`) on SLURM job arrays, as an Open Job Description template (AWS Deadline
Cloud) or with `make -j`. The farm never re-implements a stage: it schedules the stages' own
idempotent, atomic job commands and checks their outputs."""
