"""Reports of runs and experiments: wording (text), the experiment's report (summary: Markdown and
self-contained HTML), its overview figures (overview) and the results tables README quotes (readme)."""
