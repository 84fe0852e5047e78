"""A facing head on frozen stage-5 features: two convolutions with mean and max pooling
against an MLP on the plain mean, on 700 augmented training views (600 fit, 100 test).

    python docs/diagnostics/facing_head_probe.py   # needs data/pifu/stage5.safetensors, data/pifu/train_views
"""
import torch, numpy as np, time
from torch import nn
import torch.nn.functional as F
torch.set_num_threads(2)
from pifu.checkpoint import load_model
from pifu.data import SingleImageDataset, SamplingConfig, AugmentConfig
m, _ = load_model('data/pifu/stage5.safetensors'); m.eval()
ds = SingleImageDataset('data/pifu/train_views', 256, 1.1, SamplingConfig(points_per_view=64), AugmentConfig(), scans=[f'scan_{i:05d}' for i in range(78)], seed=0)
rng = np.random.default_rng(0)
idx = rng.choice(len(ds), 700, replace=False)
X, Y = [], []
t = time.time()
with torch.no_grad():
    for k, i in enumerate(idx):
        it = ds.item(int(i), 0)
        X.append(m.encoder(it['image'][None])[-1][0]); Y.append(it['facing'])
X, Y = torch.stack(X), torch.stack(Y)
print('encoded', X.shape, time.time() - t, flush=True)
C = X.shape[1]
class Head(nn.Module):
    def __init__(s):
        super().__init__()
        s.conv = nn.Sequential(nn.Conv2d(C, C, 3, 2, 1), nn.GroupNorm(8, C), nn.ReLU(), nn.Conv2d(C, C, 3, 2, 1), nn.GroupNorm(8, C), nn.ReLU())
        s.fc = nn.Sequential(nn.Linear(2 * C, C), nn.ReLU(), nn.Linear(C, 3))
    def forward(s, x):
        h = s.conv(x); return s.fc(torch.cat([h.mean((2, 3)), h.amax((2, 3))], 1))
class Pool(nn.Module):
    def __init__(s):
        super().__init__(); s.fc = nn.Sequential(nn.Linear(C, C), nn.ReLU(), nn.Linear(C, 3))
    def forward(s, x): return s.fc(x.mean((2, 3)))
for name, H in (('conv', Head), ('meanpool', Pool)):
    torch.manual_seed(0); h = H(); opt = torch.optim.Adam(h.parameters(), 2e-3)
    tr, te = slice(0, 600), slice(600, 700)
    t = time.time()
    for step in range(600):
        b = torch.randint(0, 600, (16,))
        loss = ((h(X[b]) - Y[b]) ** 2).sum(1).mean()
        opt.zero_grad(); loss.backward(); opt.step()
        if step % 150 == 149:
            with torch.no_grad():
                P = h(X[te]); ang = torch.rad2deg(torch.arccos(F.cosine_similarity(P, Y[te]).clamp(-1, 1))).mean()
                Ptr = h(X[:100]); angtr = torch.rad2deg(torch.arccos(F.cosine_similarity(Ptr, Y[:100]).clamp(-1, 1))).mean()
            print(name, step + 1, 'train loss %.3f' % loss.item(), 'train-angle %.1f test-angle %.1f' % (angtr, ang), '%.0fs' % (time.time() - t), flush=True)
