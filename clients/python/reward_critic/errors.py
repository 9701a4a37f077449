"""Errors raised by the client, one class per gRPC status the server uses. Each also
derives from the builtin a Python caller would catch: ``InvalidArgument`` and
``OutOfRange`` are ``ValueError``s, ``NotFound`` a ``LookupError``, ``Unauthenticated``
and ``PermissionDenied`` ``PermissionError``s, ``Unavailable`` a ``ConnectionError``,
``DeadlineExceeded`` a ``TimeoutError``."""

from __future__ import annotations

from typing import Any

import grpc


class RewardCriticError(Exception):
    """A failed call. ``code`` is the gRPC status, ``message`` the server's text."""

    def __init__(self, message: str, code: grpc.StatusCode | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.code = code


class InvalidArgument(RewardCriticError, ValueError):
    """A bad config or batch. ``field`` is the field at fault (``"n_bins"``, ``"obs"``,
    ``"confusion_matrix[2]"``), from the status's ``google.rpc.BadRequest`` detail; the
    message names it too."""

    def __init__(self, message: str, code: grpc.StatusCode | None = None, field: str | None = None) -> None:
        super().__init__(message, code)
        self.field = field


class NotFound(RewardCriticError, LookupError):
    """No such session."""


class Unauthenticated(RewardCriticError, PermissionError):
    """Missing or unknown token."""


class PermissionDenied(RewardCriticError, PermissionError):
    """The session belongs to another token."""


class ResourceExhausted(RewardCriticError):
    """Over a server limit (sessions, batch samples, feature width), or over the caller's
    tenant's own limit: then ``subject`` names the tenant (``"tenant:<id>"``, from the
    status's ``google.rpc.QuotaFailure`` detail), otherwise it is ``None``."""

    def __init__(self, message: str, code: grpc.StatusCode | None = None, subject: str | None = None) -> None:
        super().__init__(message, code)
        self.subject = subject


class OutOfRange(RewardCriticError, ValueError):
    """A message over the server's transport limit."""


class Unavailable(RewardCriticError, ConnectionError):
    """The server is unreachable, loading or shutting down; safe calls are retried."""


class DeadlineExceeded(RewardCriticError, TimeoutError):
    """The call's deadline (the client's ``timeout``) passed before the answer came."""


_BY_CODE: dict[grpc.StatusCode | None, type[RewardCriticError]] = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDenied,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.OUT_OF_RANGE: OutOfRange,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: DeadlineExceeded,
}


def _details(e: grpc.RpcError) -> list[Any]:
    """The status's google.rpc details (packed ``Any`` messages), if any."""
    from grpc_status import rpc_status

    try:
        status = rpc_status.from_call(e)  # type: ignore[arg-type]  # a raised RpcError is also a grpc.Call
    except (ValueError, AttributeError):
        return []
    return list(status.details) if status is not None else []


def _bad_request_field(e: grpc.RpcError) -> str | None:
    """The first field violation of the status's google.rpc.BadRequest detail, if any."""
    from google.rpc import error_details_pb2

    for detail in _details(e):
        if detail.Is(error_details_pb2.BadRequest.DESCRIPTOR):
            bad = error_details_pb2.BadRequest()
            detail.Unpack(bad)
            if bad.field_violations:
                return str(bad.field_violations[0].field)
    return None


def _quota_subject(e: grpc.RpcError) -> str | None:
    """The first violation's subject of the status's google.rpc.QuotaFailure detail, if any."""
    from google.rpc import error_details_pb2

    for detail in _details(e):
        if detail.Is(error_details_pb2.QuotaFailure.DESCRIPTOR):
            quota = error_details_pb2.QuotaFailure()
            detail.Unpack(quota)
            if quota.violations:
                return str(quota.violations[0].subject)
    return None


def from_rpc_error(e: grpc.RpcError) -> RewardCriticError:
    code = e.code() if hasattr(e, "code") else None
    details = e.details() if hasattr(e, "details") else str(e)
    message = details or str(code)
    if code == grpc.StatusCode.INVALID_ARGUMENT:
        return InvalidArgument(message, code, _bad_request_field(e))
    if code == grpc.StatusCode.RESOURCE_EXHAUSTED:
        return ResourceExhausted(message, code, _quota_subject(e))
    # A deadline the server sees pass first: tonic answers CANCELLED "Timeout expired",
    # which is the caller's deadline all the same.
    if code == grpc.StatusCode.CANCELLED and details == "Timeout expired":
        return DeadlineExceeded(message, grpc.StatusCode.DEADLINE_EXCEEDED)
    return _BY_CODE.get(code, RewardCriticError)(message, code)
