"""`cprl-report`: rebuild the paper's tables and figures from a results folder.

Modules, in the order data flows through them:

- `load`    finds run folders (SPEC section 7 files) and builds the tidy tables.
- `stats`   pure aggregation maths (final window, mean ± SE, bold rule, IQM, bootstrap).
- `tables`  Table D2, its IQM companion, CoT and bzip2 tables (Markdown, CSV, LaTeX).
- `figures` Figs. D2-D8 (PNG and PDF, matplotlib Agg).
- `html`    the self-contained `report.html`.
- `provenance` what made the runs (provenance.json): tables/provenance.md and the note under
  each table whose runs came from different code or versions.
- `cli`     the `cprl-report` entry point; writes everything atomically.
- `style`   method display names, order and colours shared by tables and figures.
"""

__all__ = ["load", "stats", "tables", "figures", "html", "provenance", "cli", "style"]
