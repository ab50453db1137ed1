"""`softarm report`: the paper reproduced on the simulator, and the CLI's tables.

build.build_report puts the jobs in order: runs (the report's experiments, through the service),
derived (the model-side analysis and diagnostic runs), checks (the paper's claims with verdicts),
paper_figures (what each figure shows; figures draws), sections/ (one module per markdown
section; _markdown formats). The paper's numbers come from app.paper.PAPER.
"""
