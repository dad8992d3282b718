"""paper_figs: regenerates the thesis figures the project reproduces.

Empty until the figure work lands; see ARCHITECTURE.md.
"""
