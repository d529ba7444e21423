# pred_max_svs experiment: 64 SV histories per predictor step (default 256)
pred_max_svs: 64
