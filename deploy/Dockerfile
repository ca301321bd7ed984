# meshmark: one image for the daemon and the Celery workers (the command picks the role).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    MESHMARK_HOME=/var/lib/meshmark MESHMARK_CONFIG=/etc/meshmark/meshmark.toml

# pymeshlab needs OpenGL/GLU libraries even headless.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglu1-mesa libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --create-home --home-dir /var/lib/meshmark meshmark

WORKDIR /opt/meshmark
COPY pyproject.toml ./
COPY core core
COPY db db
COPY plugins plugins
COPY pipeline pipeline
RUN pip install --no-cache-dir ".[distributed]"

COPY deploy/meshmark.toml /etc/meshmark/meshmark.toml
RUN mkdir -p /srv/meshmark/inbox /srv/meshmark/outbox && chown -R meshmark /srv/meshmark
USER meshmark
VOLUME ["/var/lib/meshmark", "/srv/meshmark"]

# Default role: the drop-folder daemon. Workers override the command (see compose.yaml).
CMD ["meshmark", "watch", "/srv/meshmark/inbox", "--out", "/srv/meshmark/outbox"]
