import sys
from pathlib import Path

# tests/ holds helper modules (scenes, stages) imported by the tests.
sys.path.insert(0, str(Path(__file__).resolve().parent))
