<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="pilotcore_f16"
  guid="{ac8e0f3b-e9e7-5003-a99c-ce58dcafee3b}"
  description="Stevens &amp; Lewis F-16 (Appendix A) with first-order surface actuators, fixed-step RK4"
  generationTool="pilotcore.aircraft.fmu_build"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="pilotcore_f16"
    needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="0"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="false"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="f16_model.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="%"/>
    <Unit name="1"/>
    <Unit name="deg"/>
    <Unit name="deg/s"/>
    <Unit name="ft"/>
    <Unit name="ft/s"/>
    <Unit name="ft/s2"/>
    <Unit name="ft2"/>
    <Unit name="g"/>
    <Unit name="lbf"/>
    <Unit name="rad/s"/>
    <Unit name="s"/>
    <Unit name="slug.ft2"/>
    <Unit name="slug.ft2/s"/>
  </UnitDefinitions>

  <LogCategories>
    <Category name="logStatusError" description="Errors: an impossible start, a non-finite state, a wrong call"/>
    <Category name="logAll" description="Debug messages (only with debug logging on)"/>
  </LogCategories>

  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.01"/>

  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="weight_lbf" valueReference="0" causality="parameter" variability="fixed"
      description="Gross weight (weight / g is the mass)">
      <Real start="20490.446" unit="lbf"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="g_fps2" valueReference="1" causality="parameter" variability="fixed"
      description="Gravitational acceleration">
      <Real start="32.17" unit="ft/s2"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="jx_slugft2" valueReference="2" causality="parameter" variability="fixed"
      description="Roll moment of inertia Jx">
      <Real start="9496.0" unit="slug.ft2"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="jy_slugft2" valueReference="3" causality="parameter" variability="fixed"
      description="Pitch moment of inertia Jy">
      <Real start="55814.0" unit="slug.ft2"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="jz_slugft2" valueReference="4" causality="parameter" variability="fixed"
      description="Yaw moment of inertia Jz">
      <Real start="63100.0" unit="slug.ft2"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="jxz_slugft2" valueReference="5" causality="parameter" variability="fixed"
      description="Product of inertia Jxz (jx*jz must exceed jxz^2)">
      <Real start="982.0" unit="slug.ft2"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="wing_area_ft2" valueReference="6" causality="parameter" variability="fixed"
      description="Wing reference area S">
      <Real start="300.0" unit="ft2"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="span_ft" valueReference="7" causality="parameter" variability="fixed"
      description="Wing span b">
      <Real start="30.0" unit="ft"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="cbar_ft" valueReference="8" causality="parameter" variability="fixed"
      description="Mean aerodynamic chord">
      <Real start="11.32" unit="ft"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="xcg_ref_cbar" valueReference="9" causality="parameter" variability="fixed"
      description="Reference CG of the aerodynamic data, fraction of the mean chord">
      <Real start="0.35" unit="1"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="xcg_cbar" valueReference="10" causality="parameter" variability="fixed"
      description="Actual CG position, fraction of the mean chord">
      <Real start="0.35" unit="1"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="engine_momentum_slugft2ps" valueReference="11" causality="parameter" variability="fixed"
      description="Engine angular momentum along the body x axis">
      <Real start="160.0" unit="slug.ft2/s"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="thrust_scale" valueReference="12" causality="parameter" variability="fixed"
      description="Multiplies the thrust tables">
      <Real start="1.0" unit="1"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="actuator_bandwidth_rps" valueReference="13" causality="parameter" variability="fixed"
      description="Bandwidth of the first-order surface actuators">
      <Real start="20.2" unit="rad/s"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="elevator_limit_deg" valueReference="14" causality="parameter" variability="fixed"
      description="Elevator travel (+/-)">
      <Real start="25.0" unit="deg"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="aileron_limit_deg" valueReference="15" causality="parameter" variability="fixed"
      description="Aileron travel (+/-)">
      <Real start="21.5" unit="deg"/>
    </ScalarVariable>
    <!-- 17 -->
    <ScalarVariable name="rudder_limit_deg" valueReference="16" causality="parameter" variability="fixed"
      description="Rudder travel (+/-)">
      <Real start="30.0" unit="deg"/>
    </ScalarVariable>
    <!-- 18 -->
    <ScalarVariable name="elevator_rate_limit_dps" valueReference="17" causality="parameter" variability="fixed"
      description="Elevator actuator rate limit">
      <Real start="60.0" unit="deg/s"/>
    </ScalarVariable>
    <!-- 19 -->
    <ScalarVariable name="aileron_rate_limit_dps" valueReference="18" causality="parameter" variability="fixed"
      description="Aileron actuator rate limit">
      <Real start="80.0" unit="deg/s"/>
    </ScalarVariable>
    <!-- 20 -->
    <ScalarVariable name="rudder_rate_limit_dps" valueReference="19" causality="parameter" variability="fixed"
      description="Rudder actuator rate limit">
      <Real start="120.0" unit="deg/s"/>
    </ScalarVariable>
    <!-- 21 -->
    <ScalarVariable name="dt_s" valueReference="20" causality="parameter" variability="fixed"
      description="Internal RK4 step: each communication step is split into ceil(h / dt_s) equal RK4 steps">
      <Real start="0.01" unit="s"/>
    </ScalarVariable>
    <!-- 22 -->
    <ScalarVariable name="fault_nan_after_s" valueReference="21" causality="parameter" variability="fixed"
      description="Fault injection for testing a host: when &gt; 0, every output reads NaN once the simulated time has passed this value (fmi2DoStep still returns fmi2OK); 0 = off">
      <Real start="0.0" unit="s"/>
    </ScalarVariable>
    <!-- 23 -->
    <ScalarVariable name="init_vt_fps" valueReference="22" causality="parameter" variability="fixed"
      description="Initial true airspeed (must be &gt; 0)">
      <Real start="500.0" unit="ft/s"/>
    </ScalarVariable>
    <!-- 24 -->
    <ScalarVariable name="init_h_ft" valueReference="23" causality="parameter" variability="fixed"
      description="Initial altitude">
      <Real start="0.0" unit="ft"/>
    </ScalarVariable>
    <!-- 25 -->
    <ScalarVariable name="init_alpha_deg" valueReference="24" causality="parameter" variability="fixed"
      description="Initial angle of attack">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 26 -->
    <ScalarVariable name="init_beta_deg" valueReference="25" causality="parameter" variability="fixed"
      description="Initial sideslip angle">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 27 -->
    <ScalarVariable name="init_phi_deg" valueReference="26" causality="parameter" variability="fixed"
      description="Initial roll angle">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 28 -->
    <ScalarVariable name="init_theta_deg" valueReference="27" causality="parameter" variability="fixed"
      description="Initial pitch angle">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 29 -->
    <ScalarVariable name="init_psi_deg" valueReference="28" causality="parameter" variability="fixed"
      description="Initial heading angle">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 30 -->
    <ScalarVariable name="init_p_dps" valueReference="29" causality="parameter" variability="fixed"
      description="Initial roll rate">
      <Real start="0.0" unit="deg/s"/>
    </ScalarVariable>
    <!-- 31 -->
    <ScalarVariable name="init_q_dps" valueReference="30" causality="parameter" variability="fixed"
      description="Initial pitch rate">
      <Real start="0.0" unit="deg/s"/>
    </ScalarVariable>
    <!-- 32 -->
    <ScalarVariable name="init_r_dps" valueReference="31" causality="parameter" variability="fixed"
      description="Initial yaw rate">
      <Real start="0.0" unit="deg/s"/>
    </ScalarVariable>
    <!-- 33 -->
    <ScalarVariable name="init_pn_ft" valueReference="32" causality="parameter" variability="fixed"
      description="Initial north position">
      <Real start="0.0" unit="ft"/>
    </ScalarVariable>
    <!-- 34 -->
    <ScalarVariable name="init_pe_ft" valueReference="33" causality="parameter" variability="fixed"
      description="Initial east position">
      <Real start="0.0" unit="ft"/>
    </ScalarVariable>
    <!-- 35 -->
    <ScalarVariable name="throttle" valueReference="34" causality="input" variability="continuous"
      description="Throttle, 0 to 1 (clipped to [0, 1])">
      <Real start="0.0" unit="1"/>
    </ScalarVariable>
    <!-- 36 -->
    <ScalarVariable name="elevator_cmd_deg" valueReference="35" causality="input" variability="continuous"
      description="Elevator command (clipped to +/- elevator_limit_deg)">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 37 -->
    <ScalarVariable name="aileron_cmd_deg" valueReference="36" causality="input" variability="continuous"
      description="Aileron command (clipped to +/- aileron_limit_deg)">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 38 -->
    <ScalarVariable name="rudder_cmd_deg" valueReference="37" causality="input" variability="continuous"
      description="Rudder command (clipped to +/- rudder_limit_deg)">
      <Real start="0.0" unit="deg"/>
    </ScalarVariable>
    <!-- 39 -->
    <ScalarVariable name="vt_fps" valueReference="38" causality="output" variability="continuous"
      description="True airspeed">
      <Real unit="ft/s"/>
    </ScalarVariable>
    <!-- 40 -->
    <ScalarVariable name="alpha_deg" valueReference="39" causality="output" variability="continuous"
      description="Angle of attack">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 41 -->
    <ScalarVariable name="beta_deg" valueReference="40" causality="output" variability="continuous"
      description="Sideslip angle">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 42 -->
    <ScalarVariable name="phi_deg" valueReference="41" causality="output" variability="continuous"
      description="Roll angle">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 43 -->
    <ScalarVariable name="theta_deg" valueReference="42" causality="output" variability="continuous"
      description="Pitch angle">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 44 -->
    <ScalarVariable name="psi_deg" valueReference="43" causality="output" variability="continuous"
      description="Heading angle (not wrapped)">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 45 -->
    <ScalarVariable name="p_dps" valueReference="44" causality="output" variability="continuous"
      description="Roll rate">
      <Real unit="deg/s"/>
    </ScalarVariable>
    <!-- 46 -->
    <ScalarVariable name="q_dps" valueReference="45" causality="output" variability="continuous"
      description="Pitch rate">
      <Real unit="deg/s"/>
    </ScalarVariable>
    <!-- 47 -->
    <ScalarVariable name="r_dps" valueReference="46" causality="output" variability="continuous"
      description="Yaw rate">
      <Real unit="deg/s"/>
    </ScalarVariable>
    <!-- 48 -->
    <ScalarVariable name="pn_ft" valueReference="47" causality="output" variability="continuous"
      description="North position">
      <Real unit="ft"/>
    </ScalarVariable>
    <!-- 49 -->
    <ScalarVariable name="pe_ft" valueReference="48" causality="output" variability="continuous"
      description="East position">
      <Real unit="ft"/>
    </ScalarVariable>
    <!-- 50 -->
    <ScalarVariable name="h_ft" valueReference="49" causality="output" variability="continuous"
      description="Altitude">
      <Real unit="ft"/>
    </ScalarVariable>
    <!-- 51 -->
    <ScalarVariable name="nz_g" valueReference="50" causality="output" variability="continuous"
      description="Normal load factor -Z_aero / W">
      <Real unit="g"/>
    </ScalarVariable>
    <!-- 52 -->
    <ScalarVariable name="power_pct" valueReference="51" causality="output" variability="continuous"
      description="Engine power level">
      <Real unit="%"/>
    </ScalarVariable>
    <!-- 53 -->
    <ScalarVariable name="elevator_deg" valueReference="52" causality="output" variability="continuous"
      description="Elevator actuator position">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 54 -->
    <ScalarVariable name="aileron_deg" valueReference="53" causality="output" variability="continuous"
      description="Aileron actuator position">
      <Real unit="deg"/>
    </ScalarVariable>
    <!-- 55 -->
    <ScalarVariable name="rudder_deg" valueReference="54" causality="output" variability="continuous"
      description="Rudder actuator position">
      <Real unit="deg"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="39" dependencies=""/>
      <Unknown index="40" dependencies=""/>
      <Unknown index="41" dependencies=""/>
      <Unknown index="42" dependencies=""/>
      <Unknown index="43" dependencies=""/>
      <Unknown index="44" dependencies=""/>
      <Unknown index="45" dependencies=""/>
      <Unknown index="46" dependencies=""/>
      <Unknown index="47" dependencies=""/>
      <Unknown index="48" dependencies=""/>
      <Unknown index="49" dependencies=""/>
      <Unknown index="50" dependencies=""/>
      <Unknown index="51" dependencies=""/>
      <Unknown index="52" dependencies=""/>
      <Unknown index="53" dependencies=""/>
      <Unknown index="54" dependencies=""/>
      <Unknown index="55" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="39"/>
      <Unknown index="40"/>
      <Unknown index="41"/>
      <Unknown index="42"/>
      <Unknown index="43"/>
      <Unknown index="44"/>
      <Unknown index="45"/>
      <Unknown index="46"/>
      <Unknown index="47"/>
      <Unknown index="48"/>
      <Unknown index="49"/>
      <Unknown index="50"/>
      <Unknown index="51"/>
      <Unknown index="52"/>
      <Unknown index="53"/>
      <Unknown index="54"/>
      <Unknown index="55"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
