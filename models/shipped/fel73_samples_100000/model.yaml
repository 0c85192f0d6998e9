model_class: TorchModel
input_variables:
  QUAD:IN20:631:BCTRL:
    variable_class: TorchScalarVariable
    description: IN20 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 0.8656
    value_range: [0.6925, 1.0387]
    unit: kG
  QUAD:IN20:651:BCTRL:
    variable_class: TorchScalarVariable
    description: IN20 matching quad (fitted), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -1.2009
    value_range: [-1.4411, -0.9607]
    unit: kG
  QUAD:IN20:731:BCTRL:
    variable_class: TorchScalarVariable
    description: IN20 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 1.0155
    value_range: [0.8124, 1.2186]
    unit: kG
  QUAD:IN20:771:BCTRL:
    variable_class: TorchScalarVariable
    description: IN20 matching quad (fitted), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -1.1444
    value_range: [-1.3733, -0.9155]
    unit: kG
  QUAD:LI21:131:BCTRL:
    variable_class: TorchScalarVariable
    description: L1 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 0.7088
    value_range: [0.567, 0.8506]
    unit: kG
  QUAD:LI21:161:BCTRL:
    variable_class: TorchScalarVariable
    description: L1 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -0.9744
    value_range: [-1.1693, -0.7795]
    unit: kG
  QUAD:LI21:211:BCTRL:
    variable_class: TorchScalarVariable
    description: L1 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 1.8335
    value_range: [1.4668, 2.2002]
    unit: kG
  QUAD:LI21:271:BCTRL:
    variable_class: TorchScalarVariable
    description: MATCH1 matching quad (fitted), focusing in x, 0.108 m, integrated
      gradient
    default_value: 1.5465
    value_range: [1.2372, 1.8558]
    unit: kG
  QUAD:LI21:278:BCTRL:
    variable_class: TorchScalarVariable
    description: MATCH1 matching quad (fitted), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -1.6678
    value_range: [-2.0014, -1.3342]
    unit: kG
  QUAD:LI21:315:BCTRL:
    variable_class: TorchScalarVariable
    description: MATCH1 matching quad (fitted), focusing in x, 0.108 m, integrated
      gradient
    default_value: 1.9914
    value_range: [1.5931, 2.3897]
    unit: kG
  QUAD:LI21:335:BCTRL:
    variable_class: TorchScalarVariable
    description: MATCH1 matching quad (fitted), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -1.5321
    value_range: [-1.8385, -1.2257]
    unit: kG
  QUAD:LI21:357:BCTRL:
    variable_class: TorchScalarVariable
    description: MATCH1 matching quad (fitted), focusing in x, 0.108 m, integrated
      gradient
    default_value: 1.2218
    value_range: [0.9774, 1.4662]
    unit: kG
  QUAD:LI21:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -0.5026
    value_range: [-0.6031, -0.4021]
    unit: kG
  QUAD:LI21:501:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 0.8041
    value_range: [0.6433, 0.9649]
    unit: kG
  QUAD:LI21:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -1.1056
    value_range: [-1.3267, -0.8845]
    unit: kG
  QUAD:LI21:701:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 1.4072
    value_range: [1.1258, 1.6886]
    unit: kG
  QUAD:LI21:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -1.7087
    value_range: [-2.0504, -1.367]
    unit: kG
  QUAD:LI21:901:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 2.0102
    value_range: [1.6082, 2.4122]
    unit: kG
  QUAD:LI22:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -2.3118
    value_range: [-2.7742, -1.8494]
    unit: kG
  QUAD:LI22:301:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 2.6133
    value_range: [2.0906, 3.136]
    unit: kG
  QUAD:LI22:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -2.9148
    value_range: [-3.4978, -2.3318]
    unit: kG
  QUAD:LI22:501:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 3.2164
    value_range: [2.5731, 3.8597]
    unit: kG
  QUAD:LI22:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -3.5179
    value_range: [-4.2215, -2.8143]
    unit: kG
  QUAD:LI22:701:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 3.8194
    value_range: [3.0555, 4.5833]
    unit: kG
  QUAD:LI22:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -4.121
    value_range: [-4.9452, -3.2968]
    unit: kG
  QUAD:LI22:901:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 4.4225
    value_range: [3.538, 5.307]
    unit: kG
  QUAD:LI23:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -4.724
    value_range: [-5.6688, -3.7792]
    unit: kG
  QUAD:LI23:301:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 5.0256
    value_range: [4.0205, 6.0307]
    unit: kG
  QUAD:LI23:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -5.3271
    value_range: [-6.3925, -4.2617]
    unit: kG
  QUAD:LI23:501:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 5.6286
    value_range: [4.5029, 6.7543]
    unit: kG
  QUAD:LI23:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -5.9302
    value_range: [-7.1162, -4.7442]
    unit: kG
  QUAD:LI23:701:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 6.2317
    value_range: [4.9854, 7.478]
    unit: kG
  QUAD:LI23:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -6.5332
    value_range: [-7.8398, -5.2266]
    unit: kG
  QUAD:LI23:901:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 6.8348
    value_range: [5.4678, 8.2018]
    unit: kG
  QUAD:LI24:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -7.1363
    value_range: [-8.5636, -5.709]
    unit: kG
  QUAD:LI24:301:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 7.4378
    value_range: [5.9502, 8.9254]
    unit: kG
  QUAD:LI24:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -7.7394
    value_range: [-9.2873, -6.1915]
    unit: kG
  QUAD:LI24:501:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 8.0409
    value_range: [6.4327, 9.6491]
    unit: kG
  QUAD:LI24:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L2 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -8.3424
    value_range: [-10.0109, -6.6739]
    unit: kG
  QUAD:LI24:701:BCTRL:
    variable_class: TorchScalarVariable
    description: BC2 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 5.32
    value_range: [4.256, 6.384]
    unit: kG
  QUAD:LI24:901:BCTRL:
    variable_class: TorchScalarVariable
    description: BC2 matching quad (fitted), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -8.1142
    value_range: [-9.737, -6.4914]
    unit: kG
  QUAD:LI25:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 9.5573
    value_range: [7.6458, 11.4688]
    unit: kG
  QUAD:LI25:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -4.7253
    value_range: [-5.6704, -3.7802]
    unit: kG
  QUAD:LI25:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 5.1823
    value_range: [4.1458, 6.2188]
    unit: kG
  QUAD:LI25:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -5.1053
    value_range: [-6.1264, -4.0842]
    unit: kG
  QUAD:LI26:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 10.8391
    value_range: [8.6713, 13.0069]
    unit: kG
  QUAD:LI26:301:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -11.854
    value_range: [-14.2248, -9.4832]
    unit: kG
  QUAD:LI26:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 12.6158
    value_range: [10.0926, 15.139]
    unit: kG
  QUAD:LI26:501:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -11.7715
    value_range: [-14.1258, -9.4172]
    unit: kG
  QUAD:LI26:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 14.9765
    value_range: [11.9812, 17.9718]
    unit: kG
  QUAD:LI26:701:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -13.6039
    value_range: [-16.3247, -10.8831]
    unit: kG
  QUAD:LI26:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), focusing in x, 0.108 m, integrated gradient
    default_value: 13.3287
    value_range: [10.663, 15.9944]
    unit: kG
  QUAD:LI26:901:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 matching quad (fitted), defocusing in x, 0.108 m, integrated gradient
    default_value: -13.2236
    value_range: [-15.8683, -10.5789]
    unit: kG
  QUAD:LI27:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 7.4512
    value_range: [5.961, 8.9414]
    unit: kG
  QUAD:LI27:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -7.8424
    value_range: [-9.4109, -6.2739]
    unit: kG
  QUAD:LI27:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 8.2336
    value_range: [6.5869, 9.8803]
    unit: kG
  QUAD:LI27:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -8.6247
    value_range: [-10.3496, -6.8998]
    unit: kG
  QUAD:LI28:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 9.0159
    value_range: [7.2127, 10.8191]
    unit: kG
  QUAD:LI28:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -9.407
    value_range: [-11.2884, -7.5256]
    unit: kG
  QUAD:LI28:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 9.7982
    value_range: [7.8386, 11.7578]
    unit: kG
  QUAD:LI28:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -10.1893
    value_range: [-12.2272, -8.1514]
    unit: kG
  QUAD:LI29:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 10.5805
    value_range: [8.4644, 12.6966]
    unit: kG
  QUAD:LI29:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -10.9717
    value_range: [-13.166, -8.7774]
    unit: kG
  QUAD:LI29:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 11.3628
    value_range: [9.0902, 13.6354]
    unit: kG
  QUAD:LI29:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -11.754
    value_range: [-14.1048, -9.4032]
    unit: kG
  QUAD:LI30:201:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 12.1451
    value_range: [9.7161, 14.5741]
    unit: kG
  QUAD:LI30:401:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -12.5363
    value_range: [-15.0436, -10.029]
    unit: kG
  QUAD:LI30:601:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), focusing in x, 0.108 m, integrated
      gradient
    default_value: 12.9274
    value_range: [10.3419, 15.5129]
    unit: kG
  QUAD:LI30:801:BCTRL:
    variable_class: TorchScalarVariable
    description: L3 FODO quad (phase-advance rule), defocusing in x, 0.108 m, integrated
      gradient
    default_value: -13.3186
    value_range: [-15.9823, -10.6549]
    unit: kG
  QUAD:LTUH:620:BCTRL:
    variable_class: TorchScalarVariable
    description: LTU matching quad (fitted), focusing in x, 0.46 m, integrated gradient
    default_value: 28.7693
    value_range: [23.0154, 34.5232]
    unit: kG
  QUAD:LTUH:640:BCTRL:
    variable_class: TorchScalarVariable
    description: LTU matching quad (fitted), defocusing in x, 0.46 m, integrated gradient
    default_value: -64.3391
    value_range: [-77.2069, -51.4713]
    unit: kG
  QUAD:LTUH:660:BCTRL:
    variable_class: TorchScalarVariable
    description: LTU matching quad (fitted), focusing in x, 0.46 m, integrated gradient
    default_value: 49.775
    value_range: [39.82, 59.73]
    unit: kG
  QUAD:LTUH:680:BCTRL:
    variable_class: TorchScalarVariable
    description: LTU matching quad (fitted), defocusing in x, 0.46 m, integrated gradient
    default_value: -75.2047
    value_range: [-90.2456, -60.1638]
    unit: kG
output_variables:
  GDET:FEE1:241:ENRC:
    variable_class: TorchScalarVariable
    description: FEL pulse energy (gas detector)
    default_value: 2.298191400637819
    value_range: [0.0, 10.0]
    unit: mJ
model: model.pt
input_transformers: [input_transformer.pt]
output_transformers: [output_transformer.pt]
output_format: tensor
device: cpu
fixed_model: true
precision: single
heron:
  format: heron-state-dict/1
  architecture:
    n_inputs: 73
    n_outputs: 1
    hidden: [256, 256, 128, 64]
    activation: elu
    dropout: 0.0
    dropout_after: []
    output_activation: sigmoid
  transformer_class: botorch.models.transforms.input.AffineInputTransform
  metadata:
    trained_by: heron train fel73
    simulator: models.fel73.Fel73Simulator
    training:
      seed: 0
      n_train: 300000
      n_test: 10000
      epochs: 15
      batch_size: 256
      lr: 0.002
      hidden: [256, 256, 128, 64]
      mining_rounds: 6
      mining_starts: 2000
      mining_weight: 10
      mining_epochs: 2
      mining_lr: 0.0005
      ascent_steps: 150
      optima_starts: 256
      variant_samples: [1000, 30000, 100000]
    fit: {epochs: 45, batch_size: 256, lr: 0.002, lr_final: 1.0e-05, warmup_steps: 0,
      seed: 3}
    samples: 100000
    mined: 0
    accuracy_held_out:
      box: {r: 0.3780159861689124, mae: 0.1223325170579003}
      near: {r: 0.9323184838601949, mae: 0.1333592250378678}
      optima: {median_mJ: 0.04652382482084928, above_1mJ: 0.32421875, predicted_median_mJ: 2.995585083961487}
