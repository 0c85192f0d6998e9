model_class: TorchModel
input_variables:
  CAMR:IN20:186:R_DIST:
    variable_class: TorchScalarVariable
    description: laser spot size (rms) on the cathode
    default_value: 423.87
    value_range: [210.2, 500.0]
    unit: um
  Pulse_length:
    variable_class: TorchScalarVariable
    description: laser pulse length (FWHM)
    default_value: 1.855
    value_range: [1.818, 7.272]
    unit: ps
  FBCK:BCI0:1:CHRG_S:
    variable_class: TorchScalarVariable
    description: bunch charge
    default_value: 0.25
    value_range: [0.25, 0.25]
    unit: nC
  SOLN:IN20:121:BCTRL:
    variable_class: TorchScalarVariable
    description: gun solenoid SOL1
    default_value: 0.47797
    value_range: [0.3774, 0.4984]
    unit: kG*m
  QUAD:IN20:121:BCTRL:
    variable_class: TorchScalarVariable
    description: normal corrector quad CQ01 in SOL1
    default_value: -0.0015
    value_range: [-0.021, 0.021]
    unit: kG
  QUAD:IN20:122:BCTRL:
    variable_class: TorchScalarVariable
    description: skew corrector quad SQ01 in SOL1
    default_value: -0.00069
    value_range: [-0.021, 0.021]
    unit: kG
  ACCL:IN20:300:L0A_ADES:
    variable_class: TorchScalarVariable
    description: L0A amplitude
    default_value: 58.0
    value_range: [58.0, 58.0]
    unit: MV
  ACCL:IN20:300:L0A_PDES:
    variable_class: TorchScalarVariable
    description: L0A phase
    default_value: -9.536
    value_range: [-25.0, 10.0]
    unit: deg
  ACCL:IN20:400:L0B_ADES:
    variable_class: TorchScalarVariable
    description: L0B amplitude
    default_value: 70.0
    value_range: [70.0, 70.0]
    unit: MV
  ACCL:IN20:400:L0B_PDES:
    variable_class: TorchScalarVariable
    description: L0B phase
    default_value: 9.856
    value_range: [-25.0, 10.0]
    unit: deg
  QUAD:IN20:361:BCTRL:
    variable_class: TorchScalarVariable
    description: QA01
    default_value: -2.0006
    value_range: [-4.318, -1.08]
    unit: kG
  QUAD:IN20:371:BCTRL:
    variable_class: TorchScalarVariable
    description: QA02
    default_value: 2.0006
    value_range: [1.091, 4.31]
    unit: kG
  QUAD:IN20:425:BCTRL:
    variable_class: TorchScalarVariable
    description: QE01
    default_value: -1.08076
    value_range: [-7.5598, -1.08076]
    unit: kG
  QUAD:IN20:441:BCTRL:
    variable_class: TorchScalarVariable
    description: QE02
    default_value: -0.1794
    value_range: [-1.078, 7.56]
    unit: kG
  QUAD:IN20:511:BCTRL:
    variable_class: TorchScalarVariable
    description: QE03
    default_value: 2.8522
    value_range: [-1.079, 7.558]
    unit: kG
  QUAD:IN20:525:BCTRL:
    variable_class: TorchScalarVariable
    description: QE04
    default_value: -3.2184
    value_range: [-7.558, -1.08]
    unit: kG
output_variables:
  OTRS:IN20:571:XRMS:
    variable_class: TorchScalarVariable
    description: horizontal rms size at OTR2
    default_value: 262.0
    value_range: [0.0, 20000.0]
    unit: um
  OTRS:IN20:571:YRMS:
    variable_class: TorchScalarVariable
    description: vertical rms size at OTR2
    default_value: 143.0
    value_range: [0.0, 20000.0]
    unit: um
  sigma_z:
    variable_class: TorchScalarVariable
    description: rms bunch length at OTR2
    default_value: 0.00036
    value_range: [0.0, 0.01]
    unit: m
  norm_emit_x:
    variable_class: TorchScalarVariable
    description: normalized emittance x
    default_value: 9.4e-07
    value_range: [0.0, 0.0001]
    unit: m*rad
  norm_emit_y:
    variable_class: TorchScalarVariable
    description: normalized emittance y
    default_value: 1.1e-06
    value_range: [0.0, 0.0001]
    unit: m*rad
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
    n_inputs: 16
    n_outputs: 5
    hidden: [48, 96, 192, 300, 192, 96, 48, 24, 12]
    activation: elu
    dropout: 0.05
    dropout_after: [2, 3, 4, 5, 6, 7]
    output_activation: exp
  transformer_class: botorch.models.transforms.input.AffineInputTransform
  metadata:
    trained_by: heron train injector
    simulator: models.injector.InjectorSimulator
    training:
      seed: 0
      n_train: 100000
      n_test: 10000
      epochs: 30
      batch_size: 256
      lr: 0.002
      variant_grades: {poor: -0.13, fair: 0.35, good: 0.69}
      variant_epoch_grid: [0, 1, 2, 5, 10, 20, 40, 80]
      variant_r_tolerance: 0.05
      variant_restarts: 10
      variant_samples: 1280
      variant_batch_size: 64
      variant_lr: 0.0005
      variant_selection_samples: 10000
    fit: {restart: 9, epochs: 10, seed: 9, samples: 1280, batch_size: 64, lr: 0.0005}
    accuracy_held_out:
      f: {restart: 9, epochs: 10, r: 0.3640425085516254, mae: 2.22476070154718, box_r: 0.37253176733214627,
        box_mae: 2.154933854678418}
