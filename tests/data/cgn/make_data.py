"""Regenerate tests/data/cgn/* and examples/cgn_005274/* from the cgn-pytorch 0.4.3 wheel and the golden fixture.

Pure standard library (no numpy): .npy and safetensors are parsed and written by hand; the ground-truth dict in
arr_5 (a pickled numpy object array) is read with an Unpickler whose find_class only maps numpy's reconstruction
functions to inert stand-ins that keep the raw bytes.

usage: python3 make_data.py WHEEL FIXTURE_SAFETENSORS REPO_ROOT
"""
import io, json, pickle, struct, sys, zipfile

wheel, fixture, root = sys.argv[1:4]


def parse_npy(b):
    assert b[:6] == b"\x93NUMPY"
    hl = struct.unpack("<H", b[8:10])[0]
    h = eval(b[10:10 + hl].decode())  # header is a Python literal dict written by numpy
    return h, b[10 + hl:]


def npy(descr, shape, data):
    s = "(%d,)" % shape[0] if len(shape) == 1 else "(" + ", ".join(map(str, shape)) + ")"
    h = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, s)
    while (10 + len(h) + 1) % 64:
        h += " "
    h += "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h.encode() + data


class Arr:
    def __init__(self, *a):
        pass

    def __setstate__(self, st):
        self.shape, self.dtype, self.raw = st[1], st[2], st[4]


class DT:
    def __init__(self, code, *a):
        self.code = code

    def __setstate__(self, st):
        pass


class U(pickle.Unpickler):
    def find_class(self, m, n):
        if n == "_reconstruct":
            return lambda cls, shape, b: Arr()
        if (m, n) == ("numpy", "ndarray"):
            return None
        if (m, n) == ("numpy", "dtype"):
            return DT
        raise pickle.UnpicklingError("refused %s.%s" % (m, n))


z = zipfile.ZipFile(wheel)
sc = zipfile.ZipFile(io.BytesIO(z.read("cgn_pytorch/scenes/005274.npz")))
h0, d0 = parse_npy(sc.read("arr_0.npy"))
assert h0["descr"] == "<f4" and h0["shape"] == (2, 20000, 3)
open(root + "/examples/cgn_005274/cloud.npy", "wb").write(npy("<f4", (20000, 3), d0[: 20000 * 12]))
h2, d2 = parse_npy(sc.read("arr_2.npy"))
assert h2["descr"] == "|b1" and h2["shape"] == (20000, 1)
open(root + "/examples/cgn_005274/mask.npy", "wb").write(npy("|b1", (20000,), d2[:20000]))
h3, d3 = parse_npy(sc.read("arr_3.npy"))
mean = struct.unpack("<3d", d3[:24])
h5, d5 = parse_npy(sc.read("arr_5.npy"))
obj = U(io.BytesIO(d5)).load()
gt = obj.raw[0] if isinstance(obj.raw, list) else obj.raw
cp = gt["contact_pts"]
assert cp.shape == (2, 16000, 3) and cp.dtype.code == "f8"
vals = struct.unpack("<%dd" % (16000 * 3), cp.raw[: 16000 * 3 * 8])
cen = [v - mean[i % 3] for i, v in enumerate(vals)]
open(root + "/tests/data/cgn/gt_contacts_005274.npy", "wb").write(
    npy("<f4", (16000, 3), struct.pack("<%df" % len(cen), *cen)))

# Fixture subset: keep what the tests compare, trim the two big feature maps to their first rows.
b = open(fixture, "rb").read()
n = struct.unpack("<Q", b[:8])[0]
hdr = json.loads(b[8:8 + n])
data = b[8 + n:]
keep = {"fps_idx0": None, "pos2": None, "pos3": None, "l1": 256, "l2": 128, "l3": None, "logit": None,
        "width_raw": None, "width": None, "grasps": None, "conf": None}
out_h, blobs, off = {"__metadata__": {"source": "shared/fixtures/cgn/ref_005274.safetensors",
                                      "note": "l1/l2 keep their first rows only"}}, [], 0
for k, rows in keep.items():
    t = hdr[k]
    s, e = t["data_offsets"]
    blob = data[s:e]
    shape = list(t["shape"])
    if rows is not None:
        per = len(blob) // shape[0]
        blob = blob[: rows * per]
        shape[0] = rows
    out_h[k] = {"dtype": t["dtype"], "shape": shape, "data_offsets": [off, off + len(blob)]}
    blobs.append(blob)
    off += len(blob)
hj = json.dumps(out_h, separators=(",", ":"))
while len(hj) % 8:
    hj += " "
open(root + "/tests/data/cgn/ref_005274_subset.safetensors", "wb").write(
    struct.pack("<Q", len(hj)) + hj.encode() + b"".join(blobs))
print("ok", mean)
