"""Signs one command for a keyed `cannula record --commands udp:HOST:PORT?key=FILE`
with Python's own hmac and hashlib (not our code), as docs/real-bench.md shows a
lab's sender doing it. Usage: udp_sign.py KEYFILE SEQ JSON_OBJECT
Prints the datagram: the JSON with "seq" added, one space, hmac=<64 hex>."""
import hashlib
import hmac
import json
import sys

key_file, seq, command = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
key = bytes.fromhex("".join(open(key_file).read().split()))
body = json.dumps({**command, "seq": seq}).encode()
print((body + b" hmac=" + hmac.new(key, body, hashlib.sha256).hexdigest().encode()).decode())
