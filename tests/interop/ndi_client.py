"""NDI's own C library (PyPI `ndicapi`, module `ndicapy`) as the host of an
Aurora: it opens the serial port given, follows NDI's documented start-up
sequence, reads PHINF 0021 at NDI's offsets and polls BX and TX with ndicapy's
own getters. Prints one JSON object of what it saw. None of this is our code:
it checks `cannula emulate aurora` against a client that is not ours.

Usage: ndi_client.py PORT [POLLS]
"""
import json
import sys
import time

import ndicapy as ndi




def rotate_inverse(q, v):
    """v rotated by the inverse of unit quaternion q = (q0, qx, qy, qz)."""
    w, x, y, z = q
    # R^T v, with R from the quaternion (plain arithmetic, not our code).
    r = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return [sum(r[i][k] * v[i] for i in range(3)) for k in range(3)]


def tip_in_reference(frame, ref, tip):
    """T_ref^-1 . T_tip position (mm) from ndicapy's transforms, or None when one is missing."""
    a, b = frame["tools"].get(ref), frame["tools"].get(tip)
    if not isinstance(a, dict) or not isinstance(b, dict):
        return None
    ta, tb = a["transform"], b["transform"]
    if not isinstance(ta, (list, tuple)) or not isinstance(tb, (list, tuple)):
        return None
    d = [tb[4 + i] - ta[4 + i] for i in range(3)]
    return rotate_inverse(ta[0:4], d)


def main():
    port = sys.argv[1]
    polls = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    out = {"errors": [], "bad_crc": 0}
    dev = ndi.ndiOpen(port)
    if dev is None:
        print(json.dumps({"open": False}))
        return 1

    def cmd(text):
        # ndicapy raises OSError for an error reply or a reply with a bad CRC.
        try:
            return ndi.ndiCommand(dev, text)
        except OSError as e:
            if ndi.ndiGetError(dev) == ndi.NDI_BAD_CRC or "Bad CRC" in str(e):
                out["bad_crc"] += 1
            else:
                out["errors"].append({"command": text, "error": str(e)})
            return None

    out["init"] = cmd("INIT:")
    # Free the port handles that need it, initialize, then enable (NDI's sequence).
    cmd("PHSR:01")
    for i in range(ndi.ndiGetPHSRNumberOfHandles(dev)):
        cmd("PHF:%02X" % ndi.ndiGetPHSRHandle(dev, i))
    cmd("PHSR:02")
    handles = [ndi.ndiGetPHSRHandle(dev, i) for i in range(ndi.ndiGetPHSRNumberOfHandles(dev))]
    for h in handles:
        cmd("PINIT:%02X" % h)
    cmd("PHSR:03")
    for h in [ndi.ndiGetPHSRHandle(dev, i) for i in range(ndi.ndiGetPHSRNumberOfHandles(dev))]:
        cmd("PENA:%02XD" % h)
    cmd("PHSR:04")
    enabled = [ndi.ndiGetPHSRHandle(dev, i) for i in range(ndi.ndiGetPHSRNumberOfHandles(dev))]
    tools = []
    for h in enabled:
        reply = cmd("PHINF:%02X0021" % h)
        # NDI's layout: option 0001 is 33 characters (type 8, manufacturer 12,
        # revision 3, serial number 8, port status 2), then option 0020's 14
        # (device 8, system type 1, wired 1, port 2, channel 2).
        basic, location = reply[0:33], reply[33:47]
        tools.append(
            {
                "handle": h,
                "reply": reply,
                "tool_type": basic[0:8],
                "manufacturer": basic[8:20].strip(),
                "revision": basic[20:23],
                "serial_number": basic[23:31],
                "port_status": basic[31:33],
                "device": location[0:8],
                "system_type": location[8:9],
                "wired": location[9:10],
                "port": location[10:12],
                "channel": location[12:14],
            }
        )
    out["tools"] = tools
    cmd("TSTART:")
    bx, tx = [], []
    for _ in range(polls):
        cmd("BX:0801")
        frame = {"frame": ndi.ndiGetBXFrame(dev, bytes([enabled[0]])) if enabled else None, "tools": {}}
        for h in enabled:
            frame["tools"]["%02X" % h] = {
                "transform": ndi.ndiGetBXTransform(dev, bytes([h])),
                "port_status": ndi.ndiGetBXPortStatus(dev, bytes([h])),
            }
        frame["tip_in_reference_mm"] = tip_in_reference(frame, "%02X" % enabled[0], "%02X" % enabled[1]) if len(enabled) > 1 else None
        bx.append(frame)
        cmd("TX:0801")
        frame = {"frame": ndi.ndiGetTXFrame(dev, bytes([enabled[0]])) if enabled else None, "tools": {}}
        for h in enabled:
            frame["tools"]["%02X" % h] = {
                "transform": ndi.ndiGetTXTransform(dev, bytes([h])),
                "port_status": ndi.ndiGetTXPortStatus(dev, bytes([h])),
            }
        tx.append(frame)
        time.sleep(0.03)
    cmd("TSTOP:")
    out["bx"] = bx
    out["tx"] = tx
    ndi.ndiClose(dev)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
