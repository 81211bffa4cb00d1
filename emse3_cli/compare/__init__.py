"""``emse3 compare``: selectors side by side on one sequence, or synthetic sweeps overlaid.

- :mod:`.tables`: the numbers (summary rows, Table I per segment, the so(3) capture), Markdown
  tables and the one CSV writer;
- :mod:`.report`: the figures and tables of a comparison on a real sequence;
- :mod:`.synth`: synth folders overlaid.
"""
