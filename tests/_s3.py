"""A moto S3 server on loopback, the S3 API of the tests that need one (tests/test_s3_e2e.py,
tests/test_lease.py, tests/test_store_s3_reads.py): nothing leaves the machine."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from tests._service import free_port


def client(env: dict[str, str]) -> Any:
    """A boto3 S3 client of the server whose environment (from `moto_server`) is `env`."""
    import boto3

    return boto3.client(
        "s3",
        endpoint_url=env["AWS_ENDPOINT_URL"],
        aws_access_key_id=env["AWS_ACCESS_KEY_ID"],
        aws_secret_access_key=env["AWS_SECRET_ACCESS_KEY"],
        region_name=env["AWS_DEFAULT_REGION"],
    )


def server_env(port: int) -> dict[str, str]:
    """The environment that reaches an S3 server on 127.0.0.1:`port` (AWS_ENDPOINT_URL, which
    pyarrow and boto3 both honour) with test credentials, never the instance metadata."""
    return {
        "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_EC2_METADATA_DISABLED": "true",
    }


@contextmanager
def moto_server(bucket: str) -> Iterator[dict[str, str]]:
    """A moto S3 server on 127.0.0.1 (a free port) with one bucket; yields the environment
    that reaches it (AWS_ENDPOINT_URL, which pyarrow and boto3 both honour, and test
    credentials). Stopped on the way out; the test is skipped where moto is missing."""
    pytest.importorskip("moto.server")
    from moto.server import ThreadedMotoServer

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    env = server_env(port)
    try:
        client(env).create_bucket(Bucket=bucket)
        yield env
    finally:
        server.stop()
