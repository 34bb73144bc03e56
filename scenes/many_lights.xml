<?xml version="1.0"?>
<!-- A room (6 x 3 x 8.5, the camera inside) with coloured cubes and spheres, lit only by
     32 small square area lights (0.24 x 0.24) set in the ceiling on an 8 x 4 grid, each of a
     slightly different colour (warm to cool white) and radiance.
     Render at 512²:  ./lc render scenes/many_lights.xml -o many_lights.exr -D res=512 -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>
    <default name="integrator" value="lightcuts"/>

    <integrator type="$integrator"/>

    <sensor type="perspective">
        <float name="fov" value="60"/>
        <transform name="to_world">
            <lookat origin="0, 1.6, 5.3" target="0, 0.85, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="diffuse" id="wall"><rgb name="reflectance" value="0.70, 0.68, 0.64"/></bsdf>
    <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.45, 0.38, 0.30"/></bsdf>
    <bsdf type="diffuse" id="back"><rgb name="reflectance" value="0.50, 0.60, 0.70"/></bsdf>
    <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.70, 0.12, 0.08"/></bsdf>
    <bsdf type="diffuse" id="blue"><rgb name="reflectance" value="0.10, 0.22, 0.65"/></bsdf>
    <bsdf type="diffuse" id="yellow"><rgb name="reflectance" value="0.75, 0.60, 0.12"/></bsdf>
    <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.15, 0.50, 0.20"/></bsdf>
    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.80, 0.80, 0.80"/></bsdf>
    <bsdf type="diffuse" id="lamp"><rgb name="reflectance" value="0, 0, 0"/></bsdf>

    <!-- The room spans x in [-3, 3], y in [0, 3], z in [-3, 5.5]; the camera stands inside it,
         near the open front end. -->
    <shape type="rectangle">  <!-- floor -->
        <transform name="to_world"><scale x="3" y="4.25"/><rotate x="1" angle="-90"/><translate z="1.25"/></transform>
        <ref id="floor"/>
    </shape>
    <shape type="rectangle">  <!-- ceiling -->
        <transform name="to_world"><scale x="3" y="4.25"/><rotate x="1" angle="90"/><translate y="3" z="1.25"/></transform>
        <ref id="wall"/>
    </shape>
    <shape type="rectangle">  <!-- back wall -->
        <transform name="to_world"><scale x="3" y="1.5"/><translate y="1.5" z="-3"/></transform>
        <ref id="back"/>
    </shape>
    <shape type="rectangle">  <!-- left wall -->
        <transform name="to_world"><scale x="4.25" y="1.5"/><rotate y="1" angle="90"/><translate x="-3" y="1.5" z="1.25"/></transform>
        <ref id="wall"/>
    </shape>
    <shape type="rectangle">  <!-- right wall -->
        <transform name="to_world"><scale x="4.25" y="1.5"/><rotate y="1" angle="-90"/><translate x="3" y="1.5" z="1.25"/></transform>
        <ref id="wall"/>
    </shape>

    <!-- Objects on the floor. -->
    <shape type="cube">  <!-- tall red box -->
        <transform name="to_world">
            <scale x="0.45" y="0.9" z="0.45"/><rotate y="1" angle="25"/><translate x="-1.6" y="0.9" z="-1.2"/>
        </transform>
        <ref id="red"/>
    </shape>
    <shape type="cube">  <!-- low blue box -->
        <transform name="to_world">
            <scale x="0.5" y="0.35" z="0.5"/><rotate y="1" angle="-20"/><translate x="1.3" y="0.35" z="-1.6"/>
        </transform>
        <ref id="blue"/>
    </shape>
    <shape type="sphere">  <!-- yellow sphere on the blue box -->
        <point name="center" x="1.3" y="1.1" z="-1.6"/>
        <float name="radius" value="0.4"/>
        <ref id="yellow"/>
    </shape>
    <shape type="sphere">  <!-- white sphere, front -->
        <point name="center" x="-0.3" y="0.55" z="0.6"/>
        <float name="radius" value="0.55"/>
        <ref id="white"/>
    </shape>
    <shape type="cube">  <!-- small green box -->
        <transform name="to_world">
            <scale value="0.3"/><rotate y="1" angle="40"/><translate x="1.5" y="0.3" z="0.9"/>
        </transform>
        <ref id="green"/>
    </shape>

    <!-- 32 ceiling lights, facing down, just below the ceiling (8 x 4 grid). -->
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-2.450" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="20.8, 17.5, 13.2"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.750" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="20.8, 22.3, 25.0"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.050" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="23.2, 19.6, 14.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-0.350" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.9, 19.1, 18.2"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="0.350" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="17.0, 17.8, 19.3"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.050" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="24.2, 22.5, 20.4"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.750" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="25.0, 23.6, 21.9"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="2.450" y="2.995" z="-2.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="25.8, 27.2, 29.5"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-2.450" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="25.8, 23.1, 19.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.750" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.5, 20.2, 21.5"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.050" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="29.7, 24.3, 17.2"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-0.350" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="21.8, 19.6, 16.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="0.350" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.2, 21.5, 25.0"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.050" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="27.3, 26.1, 24.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.750" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="26.5, 21.9, 15.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="2.450" y="2.995" z="-1.000"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.1, 17.7, 15.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-2.450" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="27.3, 27.9, 29.2"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.750" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="25.6, 22.3, 18.2"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.050" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="26.9, 24.3, 20.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-0.350" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="18.2, 19.2, 20.7"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="0.350" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="20.9, 22.8, 25.9"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.050" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="25.6, 26.3, 27.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.750" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="27.1, 25.5, 23.7"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="2.450" y="2.995" z="0.400"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="14.9, 16.6, 19.3"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-2.450" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="18.1, 19.9, 22.8"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.750" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.8, 18.9, 18.0"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-1.050" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.5, 20.2, 21.5"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="-0.350" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="16.7, 18.5, 21.3"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="0.350" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="22.8, 22.5, 22.3"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.050" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="19.8, 19.9, 20.3"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="1.750" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="26.9, 23.3, 18.7"/></emitter></shape>
    <shape type="rectangle"><transform name="to_world"><scale value="0.12"/><rotate x="1" angle="90"/><translate x="2.450" y="2.995" z="1.800"/></transform>
        <ref id="lamp"/><emitter type="area"><rgb name="radiance" value="21.4, 22.7, 24.8"/></emitter></shape>
</scene>
