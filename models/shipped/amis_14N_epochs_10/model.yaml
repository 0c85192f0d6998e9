model_class: TorchModel
input_variables:
  AMIS:Q1:CURRENT:
    variable_class: TorchScalarVariable
    description: triplet quadrupole Q1 current (focusing in x)
    default_value: 50.0
    value_range: [0.0, 100.0]
    unit: A
  AMIS:Q2:CURRENT:
    variable_class: TorchScalarVariable
    description: triplet quadrupole Q2 current (defocusing in x)
    default_value: 50.0
    value_range: [0.0, 100.0]
    unit: A
  AMIS:Q3:CURRENT:
    variable_class: TorchScalarVariable
    description: triplet quadrupole Q3 current (focusing in x)
    default_value: 50.0
    value_range: [0.0, 100.0]
    unit: A
  AMIS:Q4:CURRENT:
    variable_class: TorchScalarVariable
    description: doublet quadrupole Q4 current (defocusing in x)
    default_value: 50.0
    value_range: [0.0, 100.0]
    unit: A
  AMIS:Q5:CURRENT:
    variable_class: TorchScalarVariable
    description: doublet quadrupole Q5 current (focusing in x)
    default_value: 50.0
    value_range: [0.0, 100.0]
    unit: A
output_variables:
  transmission:
    variable_class: TorchScalarVariable
    description: target current / FC1 current
    default_value: 0.0
    value_range: [0.0, 1.0]
    unit: ''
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
    n_inputs: 5
    n_outputs: 1
    hidden: [20, 20]
    activation: tanh
    dropout: 0.0
    dropout_after: []
    output_activation: sigmoid
  transformer_class: botorch.models.transforms.input.AffineInputTransform
  metadata: {trained_on: AmisSimulator('14N'), n_train: 3000, seed: 0, evaluated_on: AmisSimulator('16O'),
    n_test: 2000, quick: false, epochs: 10, restart: 16, r_16O: 0.18726434564971325,
    mae_16O: 0.10078019752146676, target_r: -0.21}
