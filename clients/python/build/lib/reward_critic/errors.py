"""Errors raised by the client, one class per gRPC status the server uses."""

from __future__ import annotations

import grpc


class RewardCriticError(Exception):
    """A failed call. ``code`` is the gRPC status, ``message`` the server's text."""

    def __init__(self, message: str, code: grpc.StatusCode | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.code = code


class InvalidArgument(RewardCriticError):
    """A bad config or batch; the message names the field."""


class NotFound(RewardCriticError):
    """No such session."""


class Unauthenticated(RewardCriticError):
    """Missing or unknown token."""


class PermissionDenied(RewardCriticError):
    """The session belongs to another token."""


class ResourceExhausted(RewardCriticError):
    """Over a server limit (sessions, batch samples, feature width)."""


class OutOfRange(RewardCriticError):
    """A message over the server's transport limit."""


class Unavailable(RewardCriticError):
    """The server is unreachable, loading or shutting down; safe calls are retried."""


_BY_CODE = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDenied,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.OUT_OF_RANGE: OutOfRange,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
}


def from_rpc_error(e: grpc.RpcError) -> RewardCriticError:
    code = e.code() if hasattr(e, "code") else None
    details = e.details() if hasattr(e, "details") else str(e)
    return _BY_CODE.get(code, RewardCriticError)(details or str(code), code)
