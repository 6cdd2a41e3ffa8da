"""``python -m render_jobs DIR [--shard i/n] [--device auto|cpu|gpu]``: render a planned job."""
import sys

from render_jobs.job import main

if __name__ == "__main__":
    sys.exit(main())
