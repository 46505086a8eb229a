# The authors' scans (shared/realdata/wang2020, beside the checkout), for
#   python scripts/diagnose.py scans=docs/decomposition_scans.yaml out_dir=... diagnose.min_gain=0.02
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
  - char: 思
    name: si-initial
    simulated: ../../shared/realdata/wang2020/si_simulation/simu_init_dynamicBrush.png
    observed: ../../shared/realdata/wang2020/scans/Si-initial.png
  - char: 思
    name: si-opt-simple
    simulated: ../../shared/realdata/wang2020/si_simulation/si_opt_simpleBrush.png
    observed: ../../shared/realdata/wang2020/scans/Si-opt-simpleBrush.png
  - char: 我
    name: wo-initial
    simulated: ../../shared/realdata/wang2020/wo_simulation/wo_init_simu.png
    observed: ../../shared/realdata/wang2020/scans/Wo-initial.png
