<?xml version="1.0"?>
<!-- Cornell box lit by one square area light in the ceiling: the default scene.
     Render at 512²:  ./lc render scenes/cornell_box.xml -o cb.exr -D res=512 -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>
    <default name="integrator" value="lightcuts"/>

    <integrator type="$integrator"/>

    <sensor type="perspective">
        <float name="fov" value="39.3"/>
        <transform name="to_world">
            <lookat origin="0, 0, 3.9" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.725, 0.71, 0.68"/></bsdf>
    <bsdf type="diffuse" id="red"><rgb name="reflectance" value="0.63, 0.065, 0.05"/></bsdf>
    <bsdf type="diffuse" id="green"><rgb name="reflectance" value="0.14, 0.45, 0.091"/></bsdf>

    <!-- The box spans [-1, 1]³, open towards the camera (+z). -->
    <shape type="rectangle">  <!-- floor -->
        <transform name="to_world"><rotate x="1" angle="-90"/><translate y="-1"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">  <!-- ceiling -->
        <transform name="to_world"><rotate x="1" angle="90"/><translate y="1"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">  <!-- back wall -->
        <transform name="to_world"><translate z="-1"/></transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">  <!-- left wall -->
        <transform name="to_world"><rotate y="1" angle="90"/><translate x="-1"/></transform>
        <ref id="red"/>
    </shape>
    <shape type="rectangle">  <!-- right wall -->
        <transform name="to_world"><rotate y="1" angle="-90"/><translate x="1"/></transform>
        <ref id="green"/>
    </shape>
    <shape type="cube">  <!-- tall box -->
        <transform name="to_world">
            <scale x="0.3" y="0.6" z="0.3"/><rotate y="1" angle="18"/><translate x="-0.33" y="-0.4" z="-0.3"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="cube">  <!-- short box -->
        <transform name="to_world">
            <scale x="0.3" y="0.3" z="0.3"/><rotate y="1" angle="-17"/><translate x="0.35" y="-0.7" z="0.25"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="rectangle">  <!-- area light, just below the ceiling, facing down -->
        <transform name="to_world">
            <scale x="0.25" y="0.2"/><rotate x="1" angle="90"/><translate y="0.998"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="17, 12, 4"/></emitter>
    </shape>
</scene>
