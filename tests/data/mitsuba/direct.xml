<scene version="3.0.0">
    <!-- A box on a ground plane under one square area light: the scene of README.md's
         direct-lighting example, loadable by torchvec.load_mitsuba and by Mitsuba 3. -->
    <default name="res" value="64"/>
    <integrator type="direct"/>
    <sensor type="perspective" id="cam">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 3, 6" target="0, 0.5, 0" up="0, 1, 0"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <bsdf type="diffuse" id="grey">
        <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
    </bsdf>
    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <scale value="4"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <ref id="grey"/>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world">
            <scale value="0.5"/>
            <translate y="0.5"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.8, 0.3, 0.2"/>
        </bsdf>
    </shape>
    <shape type="rectangle" id="lamp">
        <transform name="to_world">
            <scale value="0.5"/>
            <rotate x="1" angle="90"/>
            <translate x="0.5" y="3"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="10, 10, 10"/>
        </emitter>
    </shape>
</scene>
