# The image of sweep-job.yaml: the repository with the release trainer built.
#   docker build -f scripts/cluster/Dockerfile -t bess-trainer:latest .
FROM rust:1-bookworm
WORKDIR /repo
COPY . .
RUN cargo build --release --locked -p bess-trainer
