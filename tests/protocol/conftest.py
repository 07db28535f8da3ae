import sys
from pathlib import Path

# hostile.py, shared with the ground-station tests and their agent processes
sys.path.insert(0, str(Path(__file__).parent))
