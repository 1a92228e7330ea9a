"""Errors of the loopd client: every failed call raises :class:`LoopdError`, which names the gRPC
status code and carries the server's message."""

import grpc


class LoopdError(Exception):
    """A call to loopd failed.

    Attributes:
        code: the gRPC status code (``grpc.StatusCode.INVALID_ARGUMENT``, ...).
        message: the server's explanation (what is wrong and what to do).
        call: which client call failed (``"CreateSession"``, ...).
    """

    def __init__(self, code: grpc.StatusCode, message: str, call: str):
        self.code = code
        self.message = message
        self.call = call
        super().__init__(f"{call}: {code.name}: {message}")


class KeyframeRejected(LoopdError):
    """The server refused one keyframe of a stream (the stream itself stays usable).

    Attributes:
        keyframe_id: the refused keyframe.
        retry_after_ms: for RESOURCE_EXHAUSTED, when to resend (0 otherwise).
    """

    def __init__(self, code: grpc.StatusCode, message: str, keyframe_id: int,
                 retry_after_ms: int = 0):
        self.keyframe_id = keyframe_id
        self.retry_after_ms = retry_after_ms
        super().__init__(code, message, f"StreamKeyframes (keyframe {keyframe_id})")


def from_rpc_error(err: grpc.RpcError, call: str) -> LoopdError:
    code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = err.details() if hasattr(err, "details") else str(err)
    return LoopdError(code, details or "", call)


def status_code(number: int) -> grpc.StatusCode:
    """The grpc.StatusCode of a numeric code (as in ``Rejected.code``)."""
    for c in grpc.StatusCode:
        if c.value[0] == number:
            return c
    return grpc.StatusCode.UNKNOWN
