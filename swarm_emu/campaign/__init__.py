"""Campaigns: a scenario swept over its keys and seeds, run on Dask, collected in one table.

    spec     every campaign key, declared once (the JSON Schema and the errors come from it)
    load     the campaign file in, its points out (each held to the scenario's rules before anything runs)
    point    one point, run where a worker is (sim in the worker's process, lockstep/realtime as `up`)
    runner   the points on an embedded or external Dask cluster: rows as they come, the table, the verdict
    table    rows, the points.jsonl journal, results.parquet
    expect   the campaign's expectations judged on its rows (JUnit cases)
    report   figures and report.md from the table alone (`swarm-emu report`)
commands the CLI's sweep and report, mounted by swarm_emu.cli
"""
