"""Is there facing in stage 5's pooled features? Ridge regression from the mean of each
stack's features to the true facing, on 160 training views (120 fit, 40 test).

    python docs/diagnostics/facing_ridge_probe.py   # needs data/pifu/stage5.safetensors, data/pifu/train_views
"""
import torch, numpy as np
torch.set_num_threads(1)
from pifu.checkpoint import load_model
from pifu.data import SingleImageDataset, SamplingConfig, AugmentConfig
m, _ = load_model('data/pifu/stage5.safetensors'); m.eval()
ds = SingleImageDataset('data/pifu/train_views', 256, 1.1, SamplingConfig(points_per_view=64), None, scans=[f'scan_{i:05d}' for i in range(0, 60, 3)], seed=0)
X, Y = [], []
rng = np.random.default_rng(0)
idx = rng.choice(len(ds), 160, replace=False)
with torch.no_grad():
    for i in idx:
        it = ds.item(int(i), 0)
        feats = m.encoder(it['image'][None])
        X.append(torch.cat([f.mean((2, 3)) for f in feats], 1)[0].numpy()); Y.append(it['facing'].numpy())
X, Y = np.array(X), np.array(Y)
print('feature std across images', X.std(0).mean(), 'mean abs', np.abs(X).mean())
n = 120
from numpy.linalg import lstsq
A = np.c_[X, np.ones(len(X))]
for lam in (1e-3, 1e-1, 1.0):
    W = np.linalg.solve(A[:n].T @ A[:n] + lam * np.eye(A.shape[1]), A[:n].T @ Y[:n])
    P = A[n:] @ W
    cos = (P * Y[n:]).sum(1) / np.linalg.norm(P, axis=1)
    print('ridge', lam, 'test mse', ((P - Y[n:]) ** 2).sum(1).mean(), 'mean angle', np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())
