"""placeholder"""
from pathlib import Path
from .store import Store, write_table

def write_paper_report(results, plan, points, command=""):
    st = Store(results)
    return write_table(st.records(), Path(results) / "runs.csv")
