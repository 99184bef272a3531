"""visirl_compute: the compute helpers every stage shares; no rclpy, nothing here knows about ROS.

- configs:      per-component config dataclasses from YAML / dicts / FIELD=VALUE, their field docstrings
- flags:        a config dataclass as argparse flags (one `--field` per field) and back
- checkpoint:   safetensors checkpoints (model, optimiser, config, step, RNG state), loaded without unpickling
- files:        files written atomically (temp file + rename), JSON included
- threads:      the thread ledger: each torch process takes its share of the cores
- precision:    bfloat16 autocast where the CPU has AMX / AVX512-BF16, else fp32
- workers:      worker pools and task graphs on a local (or joined) Ray, or in process
- stats:        Wilson intervals, exact McNemar, Spearman, AUC
- memory:       a process's resident memory
- log_once:     log each kind of problem once, count the rest
- training:     a resumable trainer's loop bookkeeping (curve, progress bar, checkpoint steps, seconds), its
                JSON record and loss plot
- code_version: a hash of the workspace modules a job runs (pipeline stage keys)
"""
