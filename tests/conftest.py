import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("dmarl_msgs_py", "dmarl_sim", "dmarl_agent", "dmarl_tools"):
    path = str(ROOT / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)
os.environ.setdefault("MPLBACKEND", "Agg")
# one intra-op thread per test process (and its children): the tests' networks are small, and OpenMP's spinning
# threads slow to a crawl beside other busy processes (a loaded machine, CI's two cores)
os.environ.setdefault("OMP_NUM_THREADS", "1")
# every ROS process of the tests (this one and every child) discovers on loopback only (DESIGN.md, DDS rules)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
