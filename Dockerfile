# boxpush in a container: every role is `docker run IMAGE <role> ...` (ENTRYPOINT is `boxpush`).
#
# Layers are ordered so that a code change reinstalls nothing: the dependencies come from
# pyproject.toml alone, the project itself is installed last with --no-deps.
# Works with the real python:3.11-slim and with the local stand-in that
# tests/compose/prepare.sh builds offline (docs/compose.md).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    BOXPUSH_LOG=INFO

# An unprivileged user, and the state directories it owns (the coordinator's, the robots'
# configuration files, the fleet's credentials; a named volume mounted there starts with this
# owner).
RUN groupadd --gid 10001 boxpush \
    && useradd --uid 10001 --gid 10001 --home-dir /app --no-create-home --shell /usr/sbin/nologin boxpush \
    && mkdir -p /app /var/lib/boxpush/robots /var/lib/boxpush/credentials \
    && chown -R boxpush:boxpush /var/lib/boxpush

WORKDIR /app

# 1. Dependencies, from pyproject.toml only: cached until pyproject.toml changes.
COPY pyproject.toml ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + ['setuptools>=77', 'wheel']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# 2. The project: no downloads, no dependency resolution.
COPY . .
RUN pip install --no-deps --no-build-isolation . \
    && rm -rf build ./*.egg-info \
    && python -c "import fleet.cli, protocol.session"

USER boxpush
ENTRYPOINT ["boxpush"]
CMD ["--help"]
