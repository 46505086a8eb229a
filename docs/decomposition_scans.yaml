# The authors' scans (shared/realdata/wang2020, beside the checkout), for
#   python scripts/diagnose.py scans=docs/decomposition_scans.yaml out_dir=...
entries:
  - char: 思
    name: si-opt-dynamic
    simulated: ../../shared/realdata/wang2020/si_simulation/simu_opt_dynamicBrush.png
    observed:
      - ../../shared/realdata/wang2020/scans/Si-opt-dynamic1.png
      - ../../shared/realdata/wang2020/scans/Si-opt-dynamic2.png
      - ../../shared/realdata/wang2020/scans/Si-opt-dynamic3.png
    rescans:
      - [../../shared/realdata/wang2020/scans/Si-opt-dynamic1.png, ../../shared/realdata/wang2020/scans/Si-opt-dynamic3.png]
  - char: 我
    name: wo-opt-dynamic
    simulated: ../../shared/realdata/wang2020/wo_simulation/wo_opt_deg4_simu.png
    observed:
      - ../../shared/realdata/wang2020/scans/Wo-opt-dynamic.png
      - ../../shared/realdata/wang2020/scans/Wo-opt-dynamic1.png
      - ../../shared/realdata/wang2020/scans/Wo-opt-dynamic2.png
