import importlib.util

# The adapter's tests need the `rllib` extra (`pip install -e '.[dev,rllib]'`, as CI installs); without it they are
# not collected.
collect_ignore = [] if importlib.util.find_spec("ray.rllib") else ["test_rllib.py"]
