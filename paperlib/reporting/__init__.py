"""From runs to the thesis's figures and tables: evaluation and verdicts, plots, the figure registry, the report page."""
