"""The wire format is defined once (host/link/wire.py): the firmware's header is its rendering, and
the host's formats are its layouts."""
import struct

import pytest

from hemsmc.firmware import FIRMWARE_DIR
from hemsmc.host.link import protocol as P
from hemsmc.host.link import wire as W


def test_the_firmware_header_is_the_rendering_of_the_spec():
    committed = (FIRMWARE_DIR / "protocol_wire.h").read_text()
    assert committed == W.render_header(), \
        "firmware/protocol_wire.h is stale: python3 -m hemsmc.host.link.wire > firmware/protocol_wire.h"


@pytest.mark.parametrize("real_size", [4, 8])
def test_offsets_are_those_of_struct_packing(real_size):
    """The offsets wire.py computes (and renders into the header) against struct's own packing."""
    code = {**W.CODES, "real": {4: "f", 8: "d"}[real_size]}
    for message, fields in W.LAYOUTS.items():
        at = W.offsets(message, real_size)
        for i, (name, _) in enumerate(fields):
            assert at[name] == struct.calcsize("<" + "".join(code[k] for _, k in fields[:i])), (message, name)
        assert W.body_length(message, real_size) == struct.calcsize(W.struct_format(message, real_size))


def test_codes_are_unique_and_the_host_names_them():
    codes = [code for code, _, _ in W.MESSAGES.values()]
    assert len(set(codes)) == len(codes)
    assert len({bit for _, _, bit, _ in W.RT_FLAGS}) == len(W.RT_FLAGS)
    for request, answer in W.REPLY_TO.items():
        assert W.MESSAGES[request][1] == "host" and W.MESSAGES[answer][1] == "target"
    assert P.RT_REPORT_FIELDS == W.field_names("RT_REPORT")
    assert struct.calcsize(P.RT_REPORT_FORMAT) == W.body_length("RT_REPORT", 4)
