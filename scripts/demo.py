"""``make demo``: the end-to-end demonstration of the onboard graph (see mfdi_ros/demo.py).

Usage: python scripts/demo.py [--fault 0.3,0,0,0,0,0,0] [--method nm-mfei] [--budget B]
"""
import sys

from mfdi_ros.demo import main

if __name__ == "__main__":
    sys.exit(main())
