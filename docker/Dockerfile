# One image for every shearloop role (router, sim-server, controller, viewer, recorder).
#
#   docker build -f docker/Dockerfile docker                    # public base python:3.11-slim
#   docker build -f docker/Dockerfile --build-arg BASE=shearloop-base:bookworm docker
#
# The build context is docker/; the project and its dependencies come as wheels built on the
# host by docker/build-base.sh (dependencies in .build/wheels, the project in .build/project),
# installed offline: no registry or package index is contacted during the build. The
# dependency layers stay cached while .build/wheels does not change; a code change only
# rebuilds the last small layer.
ARG BASE=python:3.11-slim

FROM ${BASE} AS deps
COPY .build/wheels /wheels
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/pip install --no-cache-dir --no-index --find-links /wheels /wheels/*.whl

FROM ${BASE}
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin shearloop \
 && mkdir -p /data/recordings \
 && chown -R 10001:10001 /data
COPY --from=deps /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba \
    MPLCONFIGDIR=/tmp/matplotlib \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1
COPY .build/project /project
RUN pip install --no-cache-dir --no-index --no-deps /project/*.whl \
 && rm -rf /project \
 && pip check \
 && shearloop controllers
COPY zenoh_router.py probe.py /opt/shearloop/
USER 10001
WORKDIR /data
ENTRYPOINT ["shearloop"]
CMD ["--help"]
