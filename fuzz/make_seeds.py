#!/usr/bin/env python3
"""Writes the seed corpus of checkpoint_fuzzer (fuzz/corpus/): small torch.save-like zips and
safetensors files, made without torch (fake torch globals, zipfile with stored entries)."""
import collections, json, os, pickle, struct, sys, types, zipfile

out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus")
os.makedirs(out, exist_ok=True)

# Fake modules so that pickle names the same globals torch.save does.
torch = types.ModuleType("torch"); utils = types.ModuleType("torch._utils")
sys.modules["torch"] = torch; sys.modules["torch._utils"] = utils
class Storage:
    def __init__(self, type_name, key, data, numel):
        self.type_name, self.key, self.data, self.numel = type_name, key, data, numel
for name in ["FloatStorage", "HalfStorage", "LongStorage", "BFloat16Storage"]:
    cls = type(name, (), {}); cls.__module__ = "torch"; setattr(torch, name, cls)
def _rebuild_tensor_v2(*args): pass
_rebuild_tensor_v2.__module__ = "torch._utils"; utils._rebuild_tensor_v2 = _rebuild_tensor_v2
class Tensor:
    def __init__(self, storage, offset, size, stride):
        self.args = (storage, offset, size, stride, False, collections.OrderedDict())
    def __reduce__(self):
        return (_rebuild_tensor_v2, self.args)

class Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, Storage):
            return ("storage", getattr(torch, obj.type_name), obj.key, "cpu", obj.numel)
        return None

def torch_file(path, obj, storages, prefix="archive"):
    import io
    buf = io.BytesIO(); Pickler(buf, protocol=2).dump(obj)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr(prefix + "/data.pkl", buf.getvalue())
        for s in storages:
            z.writestr(prefix + "/data/" + s.key, s.data)
        z.writestr(prefix + "/version", "3\n")

f = Storage("FloatStorage", "0", struct.pack("<12f", *range(12)), 12)
h = Storage("HalfStorage", "1", struct.pack("<2H", 0x3c00, 0x4000), 2)
n = Storage("LongStorage", "2", struct.pack("<q", 7), 1)
sd = collections.OrderedDict()
sd["a"] = Tensor(f, 0, (3, 4), (4, 1))
sd["b"] = Tensor(f, 5, (2, 2), (1, 4))
sd["c"] = Tensor(h, 1, (1,), (1,))
sd["bn.num_batches_tracked"] = Tensor(n, 0, (), ())
sd._metadata = collections.OrderedDict([("", {"version": 1})])
torch_file(os.path.join(out, "state_dict.pth"), sd, [f, h, n], "weights")
torch_file(os.path.join(out, "lightning.ckpt"),
           {"epoch": 1, "state_dict": collections.OrderedDict(w=Tensor(f, 2, (2,), (3,))),
            "optimizer_states": [{"state": {0: {"exp_avg": Tensor(h, 0, (2,), (1,))}},
                                  "param_groups": [{"lr": 0.1, "betas": (0.9, 0.99)}]}]},
           [f, h])
torch_file(os.path.join(out, "empty.pth"), collections.OrderedDict(), [])

def safetensors(path, tensors):
    header, data = {"__metadata__": {"config": "{}"}}, b""
    for name, (dtype, shape, raw) in tensors.items():
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    j = json.dumps(header).encode(); j += b" " * ((8 - len(j) % 8) % 8)
    with open(path, "wb") as fp:
        fp.write(struct.pack("<Q", len(j)) + j + data)
safetensors(os.path.join(out, "small.safetensors"),
            {"w": ("F32", [2, 2], struct.pack("<4f", 1, 2, 3, 4)), "n": ("I64", [], struct.pack("<q", 3)),
             "h": ("F16", [1], struct.pack("<H", 0x3c00))})
print("seeds in", out)
