<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier="vdyn_quarter_car">
    <SourceFileSet language="C99">
      <SourceFile name="quarter_car.c"/>
      <SourceFile name="fmi3_quarter_car.c"/>
    </SourceFileSet>
  </BuildConfiguration>
</fmiBuildDescription>
