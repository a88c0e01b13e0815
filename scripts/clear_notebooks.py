"""Clear outputs and execution counts of notebooks in place: ``python scripts/clear_notebooks.py NB...``."""

import sys

import nbformat

for path in sys.argv[1:]:
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    nbformat.write(nb, path)
    print(f"cleared {path}")
