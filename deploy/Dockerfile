# dexsafe on the Ray image of the Ray version pyproject.toml pins (ray[default,tune]==2.61.0), Python 3.11, CPU only.
# Build from the repository root:  docker build -f deploy/Dockerfile -t dexsafe:0.1.0 .
# Every node of a cluster (the head and the rollout workers) runs this same image: drivers and workers must agree on
# the Ray, Python and dexsafe versions. deploy/k8s/ uses it; docs/cluster.md has the bare-metal sequence.
FROM rayproject/ray:2.61.0-py311-cpu

# The image's Python (its conda) belongs to its user `ray`, uid 1000 in group users (100): install and run as that
# user, never root. Numeric, so that Kubernetes' runAsNonRoot can check it (deploy/k8s/ sets it too).
USER 1000:100
WORKDIR /home/ray/dexsafe
ENV RAY_USAGE_STATS_ENABLED=0 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# torch first, from the CPU index: PyPI's torch==2.13.0 for Linux is the CUDA build, gigabytes that a CPU cluster never
# uses. The same pins as pyproject.toml, so that the resolver installing dexsafe below keeps these.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
 && pip install "ray[default,tune]==2.61.0"

# The sources last: a code change rebuilds from here, not the dependencies above.
COPY --chown=ray:users pyproject.toml README.md ./
COPY --chown=ray:users configs ./configs
COPY --chown=ray:users learner ./learner
COPY --chown=ray:users shield ./shield
COPY --chown=ray:users service ./service
RUN pip install . \
 && python -c "import ray, torch, service; assert ray.__version__ == '2.61.0' and torch.__version__.startswith('2.13.0')" \
 && dexsafe --help >/dev/null

# Expert demonstrations are generated once per cache: on a cluster it must be a volume every node mounts (see
# docs/cluster.md), like the sweep directory.
ENV DEXSAFE_CACHE=/home/ray/.cache/dexsafe
