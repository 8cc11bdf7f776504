<?xml version="1.0" encoding="UTF-8"?>
<!-- The quarter car of vdyn as FMI 3.0 Model Exchange (rendered by estimator/fmu/build3.py:
     the placeholders are filled from estimator/fmu/contract.py and estimator/params.py). -->
<fmiModelDescription
  fmiVersion="3.0"
  modelName="vdyn.QuarterCar"
  instantiationToken="$guid"
  description="Nonlinear quarter-vehicle model (Fleps-Dezasse and Brembeck, section 4.1) as the prediction model of the SR-UKF"
  generationTool="vdyn $version (estimator/fmu/build3.py)"
  variableNamingConvention="structured">
  <ModelExchange
    modelIdentifier="$model_identifier"
    canGetAndSetFMUState="true"
    providesDirectionalDerivatives="false"/>
  <UnitDefinitions>
$units
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.004"/>
  <ModelVariables>
$variables
  </ModelVariables>
  <ModelStructure>
$structure
  </ModelStructure>
</fmiModelDescription>
