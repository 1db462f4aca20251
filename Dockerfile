# One image for every ILoSA service; compose.yaml picks the command.
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 MUJOCO_GL=egl
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY ilosa ilosa
COPY sim_bridge sim_bridge
COPY teleop teleop
COPY services services
COPY deploy deploy
RUN pip install --no-cache-dir .
# no service needs root: run as an unprivileged user that can write only /out (the --data-dir of compose.yaml)
RUN useradd --create-home --uid 10001 ilosa && mkdir -p /out && chown ilosa /out
USER ilosa
