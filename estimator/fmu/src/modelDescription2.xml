<?xml version="1.0" encoding="UTF-8"?>
<!-- The quarter car of vdyn as FMI 2.0 Model Exchange (rendered by estimator/fmu/build.py:
     the placeholders are filled from estimator/fmu/contract.py and estimator/params.py). -->
<fmiModelDescription
  fmiVersion="2.0"
  modelName="vdyn.QuarterCar"
  guid="$guid"
  description="Nonlinear quarter-vehicle model (Fleps-Dezasse and Brembeck, section 4.1) as the prediction model of the SR-UKF"
  generationTool="vdyn $version (estimator/fmu/build.py)"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <ModelExchange
    modelIdentifier="$model_identifier"
    canGetAndSetFMUstate="true"
    canNotUseMemoryManagementFunctions="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
$source_files
    </SourceFiles>
  </ModelExchange>
  <UnitDefinitions>
$units
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.004"/>
  <ModelVariables>
$variables
  </ModelVariables>
  <ModelStructure>
    <Outputs>
$outputs
    </Outputs>
    <Derivatives>
$derivatives
    </Derivatives>
    <InitialUnknowns>
$initial_unknowns
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
