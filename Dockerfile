# The image of docker-compose.yml's web and worker services. `--build-arg EXTRAS=ml` adds PyTorch and
# Ultralytics (training and detection jobs; several GB).
FROM python:3.11-slim
ARG EXTRAS=""
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY app ./app
COPY migrations ./migrations
COPY static ./static
COPY templates ./templates
# Editable: the app finds its migrations, static files and templates next to app/.
RUN pip install -e ".${EXTRAS:+[$EXTRAS]}"
VOLUME /data
EXPOSE 8000
CMD ["knots", "serve", "--host", "0.0.0.0", "--port", "8000"]
