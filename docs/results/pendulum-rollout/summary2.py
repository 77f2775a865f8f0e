"""The second grid's pick (K 256, sigma 1.5) per seed:  python summary2.py > summary-recipe2.txt"""
import json

DP = -126.18  # the DP row on reset(seed=10000..10099)
r = [json.load(open(f"recipe2-s{s}-100.json"))["mean"] for s in range(12)]
print("K 256, sigma 1.5, chosen network of e100-sN, 100 episodes of reset(seed=10000..10099):")
for s, v in enumerate(r):
    print(f"seed {s}: {v:.2f} ({v / DP - 1:.1%} from DP)")
print(f"mean {sum(r) / 12:.2f} ({sum(r) / 12 / DP - 1:.1%}); "
      f"within 3% (>= {DP * 1.03:.2f}): {sum(v >= DP * 1.03 for v in r)} of 12")
