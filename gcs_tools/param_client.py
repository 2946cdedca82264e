"""The ground station's end of the MAVLink parameter protocol
(https://mavlink.io/en/services/parameter.html), over a
:class:`gcs_tools.message_link.MessageLink`; :class:`ParamValue` is one
parameter as a PARAM_VALUE carries it (the value decoded byte-wise, PX4's).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from uuv_core.mavlink.fields import decode_text
from uuv_core.mavlink.link import mavlink
from uuv_core.mavlink.param_encoding import decode, encode

from .message_link import LinkError, MessageLink

__all__ = ["ParamValue", "ParameterClient", "param_value"]


@dataclass
class ParamValue:
    name: str
    value: float
    type: int
    index: int
    count: int


def param_value(msg) -> ParamValue:
    """A PARAM_VALUE message's parameter."""
    return ParamValue(decode_text(msg.param_id), decode(msg.param_value, msg.param_type), msg.param_type,
                      msg.param_index, msg.param_count)


class ParameterClient:
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET to the link's
    target, each with its retries."""

    def __init__(self, link: MessageLink):
        self.link = link

    def list_all(self, timeout: float = 60.0, retries: int = 10, quiet: float = 0.5) -> dict[str, ParamValue]:
        """Every parameter: PARAM_REQUEST_LIST, then, each time the stream has
        been ``quiet`` for that long, the missing indices re-requested one by
        one with PARAM_REQUEST_READ (the spec's recovery) -- or, while nothing
        at all has arrived, PARAM_REQUEST_LIST again.  Fails after ``retries``
        such rounds in a row without a new parameter, or after ``timeout``."""
        self.link.drain_type("PARAM_VALUE")
        system, component = self.link.target_system, self.link.target_component
        request = mavlink.MAVLink_param_request_list_message(system, component)
        self.link.send(request)
        params: dict[int, ParamValue] = {}
        count = None
        deadline = time.monotonic() + timeout
        fruitless = 0
        progress = False
        while time.monotonic() < deadline:
            msg = self.link.wait_type("PARAM_VALUE", quiet)
            if msg is not None:
                p = param_value(msg)
                count = p.count
                if 0 <= p.index < p.count and p.index not in params:
                    params[p.index] = p
                    progress = True
                if len(params) >= count:
                    break
                continue
            fruitless = 0 if progress else fruitless + 1
            progress = False
            if fruitless > retries:
                break
            if count is None:
                self.link.send(request)  # the request or the whole answer was lost
                continue
            for index in range(count):
                if index not in params:
                    self.link.send(mavlink.MAVLink_param_request_read_message(system, component, b"", index))
        if count is None or len(params) < count:
            raise LinkError(f"parameter list incomplete: {len(params)} of {count}")
        return {p.name: p for p in params.values()}

    def get(self, name: str, timeout: float = 1.0, retries: int = 10) -> ParamValue:
        self._drain(name)
        for _ in range(retries + 1):
            self.link.send(mavlink.MAVLink_param_request_read_message(self.link.target_system,
                                                                      self.link.target_component, name.encode(), -1))
            msg = self.link.wait_type("PARAM_VALUE", timeout, where=lambda m: param_value(m).name == name)
            if msg is not None:
                return param_value(msg)
        raise LinkError(f"no PARAM_VALUE for {name}")

    def set(self, name: str, value: float, param_type: int | None = None, timeout: float = 1.0,
            retries: int = 10, settle: float = 0.25) -> ParamValue:
        """PARAM_SET; the vehicle's PARAM_VALUE answer (the old value if it refused).

        A PARAM_VALUE is the same message whether it answers this write or an
        earlier read or write, and a late, duplicated or not yet read answer
        to one of those can arrive after the write is sent.  So an answer
        with another value than the one written is not taken at once: the
        answer to this write may still follow it, and is waited for during
        ``settle`` seconds.  Only when the write, sent again after that (the
        stale answers meanwhile arrived and were dropped), is answered with
        another value once more is that answer taken for a refusal."""
        if param_type is None:
            param_type = self.get(name).type
        if param_type == mavlink.MAV_PARAM_TYPE_INT32 and float(value) != int(value):
            raise LinkError(f"{name} is an integer parameter: {value!r} is not a whole number")
        wanted = decode(encode(value, param_type), param_type)  # as PARAM_VALUE carries it

        def written(m) -> bool:
            answer = param_value(m)
            return answer.name == name and (answer.value == wanted
                                            or (math.isnan(wanted) and math.isnan(answer.value)))

        refused = None
        for _ in range(retries + 1):
            self._drain(name)
            self.link.send(mavlink.MAVLink_param_set_message(self.link.target_system, self.link.target_component,
                                                             name.encode(), encode(value, param_type), param_type))
            msg = self.link.wait_type("PARAM_VALUE", timeout, where=lambda m: param_value(m).name == name)
            if msg is None:
                continue
            if written(msg):
                return param_value(msg)
            late = self.link.wait_type("PARAM_VALUE", settle, where=written)
            if late is not None:
                return param_value(late)  # the first answer was a stale one
            if refused is not None:
                return param_value(msg)  # refused twice: the vehicle kept its value
            refused = param_value(msg)
        if refused is not None:
            return refused
        raise LinkError(f"no PARAM_VALUE answering PARAM_SET {name}")

    def _drain(self, name: str) -> None:
        self.link.drain_where(lambda m: m.get_type() == "PARAM_VALUE" and param_value(m).name == name)
