"""Dense vs sparse PyG layers on the env's graphs: one GCN forward+backward over a batch of 32 scenes.

``sparse``: each scene as a ``Data`` (edge_index from the adjacency), ``Batch.from_data_list``
per update, then ``GCNConv``; ``dense``: the padded ``(B, 14, 14)`` adjacency straight into
``DenseGCNConv`` (what :class:`gitsr.encoders.GraphEncoder` does). Same widths, same scenes,
one process; GAT and SAGE too.

    python benchmarks/graph_layers.py [--repeats 300]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from torch_geometric.data import Batch, Data
from torch_geometric.nn import DenseGATConv, DenseGCNConv, DenseSAGEConv, GATConv, GCNConv, SAGEConv

from gitsr.testing import obs_batch  # env-layout scenes without SUMO

PAIRS = {
    "gcn": (lambda i, o: GCNConv(i, o), lambda i, o: DenseGCNConv(i, o)),
    "gat": (lambda i, o: GATConv(i, o, heads=4, concat=False), lambda i, o: DenseGATConv(i, o, heads=4, concat=False)),
    "sage": (lambda i, o: SAGEConv(i, o), lambda i, o: DenseSAGEConv(i, o)),
}


def timed(fn, repeats: int) -> float:
    for _ in range(10):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    torch.manual_seed(0)
    obs = obs_batch(32, seed=0)
    x, adj, mask = obs["features"], obs["adjacency"].float(), obs["vehicle_mask"].bool()
    graphs = []
    for b in range(32):
        keep = mask[b]
        a = adj[b][keep][:, keep]
        graphs.append(Data(x=x[b][keep], edge_index=a.nonzero().t().contiguous()))
    result = {}
    for name, (sparse_cls, dense_cls) in PAIRS.items():
        s1, s2 = sparse_cls(10, 128), sparse_cls(128, 128)
        d1, d2 = dense_cls(10, 128), dense_cls(128, 128)

        def sparse(s1=s1, s2=s2):
            batch = Batch.from_data_list(graphs)  # per update: the replay buffer holds padded arrays
            h = torch.relu(s2(torch.relu(s1(batch.x, batch.edge_index)), batch.edge_index))
            h.sum().backward()

        def dense(d1=d1, d2=d2):
            h = torch.relu(d2(torch.relu(d1(x, adj, mask)), adj, mask))
            h.sum().backward()

        ts, td = timed(sparse, args.repeats), timed(dense, args.repeats)
        result[name] = {"sparse_ms": 1e3 * ts, "dense_ms": 1e3 * td, "sparse_over_dense": ts / td}
    print(json.dumps({"batch": 32, "nodes": 14, "layers": "2 x 128", **result}, indent=2))


if __name__ == "__main__":
    main()
