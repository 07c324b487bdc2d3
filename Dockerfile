# One image for every process of a run: router, world, agents, recorder.
#
#   docker build -t swarm-runtime .                          # on python:3.11-slim
#   docker build --build-arg VERSION=X ...                   # X: the package's version
#   docker build --build-arg BASE=IMAGE -t swarm-runtime .   # on any Debian-like image with
#                                                            # python3 and python3-venv
#   docker build --build-arg SCENARIOS="scenarios/a.toml scenarios/b.toml" ...
#   docker build --build-arg BASE=IMAGE --build-arg RUNTIME_BASE=SMALLER-IMAGE ...
#
# The image designs its scenarios (SCENARIOS, the case study by default) when it is built,
# into a design cache (SWARM_DESIGNS; docs/runtime.md): its processes load the design instead
# of each designing it again at start-up, and so they need no scipy, the design's optimiser.
# A process given a scenario that the cache does not hold says so and names this argument.
#
# Target "runtime" (the default the compose file builds) has no viewers, no scipy, no pip,
# no test suites and no debug symbols, and its processes run as the user swarm (uid 10001),
# not as root. Target "full" adds scipy, Rerun and matplotlib, for `swarm design`,
# `swarm analyze` and `swarm replay` inside a container.
#
# VERSION, the label org.opencontainers.image.version, is the package's version
# (swarm_runtime.__version__), which `swarm compose` writes into the compose files; a build
# given another one fails. Without it the label says "unknown"; so does
# org.opencontainers.image.source without SOURCE.
ARG BASE=python:3.11-slim
# The runtime stage's base: BASE itself, or BASE without its package manager (CI's; see
# .ci/containers). It must carry the same python3 as BASE, at the same path.
ARG RUNTIME_BASE=${BASE}

# --- build: the package, its scenarios' designs and the compiled kernels -------------------
FROM ${BASE} AS build
WORKDIR /app
ENV PATH=/opt/swarm/bin:$PATH PYTHONUNBUFFERED=1 SWARM_DESIGNS=/app/designs
# The installed package is all the processes need (swarm world, swarm agent, swarm record).
# Its source stays in /src, out of /app, the processes' directory: a copy there would
# shadow the installed package for python -c and python -m, and the kernels' cache with it.
# The package's scenarios are /app/scenarios, as in the repository, where the compose
# files' --scenario and SCENARIOS find them.
COPY pyproject.toml README.md LICENSE /src/
COPY swarm_runtime /src/swarm_runtime
RUN python3 -m venv /opt/swarm \
 && pip install --no-cache-dir /src \
 && ln -s "$(python -c 'import os, swarm_runtime as p; print(os.path.dirname(p.__file__))')/scenarios" \
      scenarios \
 && swarm warm
ARG VERSION
RUN python -c "import sys, swarm_runtime as p; v = sys.argv[1]; v in ('', p.__version__) \
or sys.exit(f'--build-arg VERSION={v}: the package is {p.__version__}')" "${VERSION:-}"
ARG SCENARIOS=scenarios/paper16.toml
# A design that runs is saved: certified (exit status 0) or on a caveat (4); a refused one fails.
RUN for f in $SCENARIOS; do swarm design "$f" --save "$SWARM_DESIGNS" >/dev/null \
      || [ $? -eq 4 ] || exit 1; done

# --- slim: what the processes of a run do not need, taken out ------------------------------
FROM build AS slim
# strip(1) comes with binutils; the wheels' vendored libraries (*.libs) are left as they are,
# since strip breaks the alignment that auditwheel's patchelf gave them.
RUN pip uninstall --quiet -y scipy \
 && SP=$(python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])") \
 && rm -rf "$SP"/pip "$SP"/pip-* "$SP"/setuptools "$SP"/setuptools-* "$SP"/pkg_resources \
           "$SP"/_distutils_hack "$SP"/distutils-precedence.pth /opt/swarm/bin/pip* \
 && find "$SP" -depth -type d \( -name tests -o -name testing_data \) -exec rm -rf {} + \
 && if ! command -v strip >/dev/null; then \
      apt-get update -q && DEBIAN_FRONTEND=noninteractive \
      apt-get install -y -q --no-install-recommends binutils >/dev/null; fi \
 && find "$SP" -name '*.so*' -not -path '*.libs/*' -exec strip --strip-unneeded {} +

# --- runtime: the base image, the slim environment and the project -------------------------
FROM ${RUNTIME_BASE} AS runtime
ARG VERSION
# Where the project's source is published (no address is recorded in the repository).
ARG SOURCE
LABEL org.opencontainers.image.title="swarm-runtime" \
      org.opencontainers.image.description="Multi-agent STL control with k-hop prescribed-performance observers, as processes over Eclipse Zenoh: the router, the world, the recorder and the agents of a run" \
      org.opencontainers.image.source="${SOURCE:-unknown}" \
      org.opencontainers.image.licenses="MIT" \
      org.opencontainers.image.version="${VERSION:-unknown}"
WORKDIR /app
ENV PATH=/opt/swarm/bin:$PATH PYTHONUNBUFFERED=1 SWARM_DESIGNS=/app/designs
COPY --from=slim /opt/swarm /opt/swarm
COPY --from=build /app /app
# The user owns nothing but the compiled kernels' cache (kernels.CACHE, named by the hash of
# their sources): numba uses a cache only where it can write, and would otherwise compile
# every kernel again in every process.
RUN useradd --uid 10001 --user-group --home-dir /app --no-create-home \
      --shell /usr/sbin/nologin swarm \
 && chown -R swarm:swarm "$(python -c 'from swarm_runtime.core import kernels; \
print(kernels.CACHE)')"
USER swarm
CMD ["swarm", "--help"]

# --- full: the runtime with the design's optimiser and the viewers -------------------------
FROM build AS full
RUN pip install --no-cache-dir '/src[viz,analysis]'
