"""Compare two generated datasets shard by shard, dataset by dataset (h5py, exact):
exit 1 and name the first difference. Usage: compare_datasets.py DIR_A DIR_B"""
import sys
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (LZ4 shards)
import numpy as np
import pyarrow.parquet as pq


def items(f):
    out = {}
    f.visititems(lambda name, obj: out.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None)
    return out


def main(a, b):
    sa = sorted(p.relative_to(a) for p in Path(a).rglob("*.h5"))
    sb = sorted(p.relative_to(b) for p in Path(b).rglob("*.h5"))
    if sa != sb:
        sys.exit(f"shards differ: {sa} vs {sb}")
    n = 0
    for rel in sa:
        with h5py.File(Path(a) / rel) as fa, h5py.File(Path(b) / rel) as fb:
            da, db = items(fa), items(fb)
            if sorted(da) != sorted(db):
                sys.exit(f"{rel}: datasets differ: {sorted(set(da) ^ set(db))[:5]}")
            for k in da:
                x, y = da[k][()], db[k][()]
                if x.shape != y.shape or x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                    sys.exit(f"{rel}:{k}: values differ")
                n += 1
    ia = pq.read_table(Path(a) / "index.parquet") if (Path(a) / "index.parquet").exists() else None
    ib = pq.read_table(Path(b) / "index.parquet") if (Path(b) / "index.parquet").exists() else None
    if (ia is None) != (ib is None) or (ia is not None and not ia.equals(ib)):
        sys.exit("index.parquet differs")
    print(f"identical: {len(sa)} shards, {n} datasets")


if __name__ == "__main__":
    main(*sys.argv[1:3])
