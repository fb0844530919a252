"""Metrics, figures and the Markdown report of a recorded run (issue 6).

    metrics.compute_metrics(run, gains, config) -> JSON-serializable dict
    metrics.compare_runs(hinf, h2)              -> H-infinity vs H2 step-window table
    figures.make_figures(runs, out_dir, ...)    -> PNG analogues of Figs. 5-13
    report.write_report(runs, out_dir, ...)     -> metrics.json + PNGs + report.md
    report.main(argv)                           -> `hybrid-team report BAG.mcap [BAG2.mcap] --out DIR`
"""
